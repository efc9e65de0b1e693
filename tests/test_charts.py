"""Charts of the benchmark and of a season: valid PNG/SVG files whose data is the run's own."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image

from tpvp.bench.planning import summarise
from tpvp.charts import STAGES, bench_charts, season_charts


def _bench_result(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    cases = []
    for space in ("hemisphere", "sphere"):
        for case in range(3):
            info = dict(view_space=space, pair=f"tomato/{case}", kind="tomato", rotation_deg=0.0, initial_view="8")
            stages = {s: float(rng.random()) for s in STAGES}
            stages["total"] = sum(stages.values())
            common = dict(movement=1.0, movement_sphere=1.0, movement_euclidean=0.9)
            cases.append(dict(info, method="tpvp", views=int(rng.integers(8, 16)), coverage=float(98 + rng.random()),
                              plan_seconds=stages["total"], stage_seconds=stages, **common))
            cases.append(dict(info, method="oracle", views=int(rng.integers(15, 22)), coverage=100.0, **common))
            curve = np.sort(rng.random(20) * 100).tolist()
            cases.append(dict(info, method="nbv_20", views=20, coverage=curve[-1], coverage_curve=curve,
                              plan_seconds=1.0, **common))
    return {"cases": cases, "summary": summarise(cases), "meta": {"n_cases": 3, "profile": "fine"}}


def _check_png(path, min_size=(400, 300)):
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] >= min_size[0] and im.size[1] >= min_size[1]
        assert len(np.unique(np.asarray(im.convert("RGB")).reshape(-1, 3), axis=0)) > 20


def _check_svg(path):
    root = ET.parse(path).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert path.stat().st_size > 10_000


def test_bench_charts_draw_the_benchmark_json(tmp_path):
    result = json.loads(json.dumps(_bench_result()))  # as read back from `tpvp bench --json`
    written = bench_charts(result, tmp_path / "plots")
    names = sorted(p.name for p in written)
    assert names == sorted(f"{stem}.{ext}" for stem in ("coverage_vs_views", "methods", "stage_seconds")
                           for ext in ("png", "svg", "json"))
    for p in written:
        {"png": _check_png, "svg": _check_svg, "json": lambda _: None}[p.suffix[1:]](p)
    cases = result["cases"]
    cov = json.loads((tmp_path / "plots" / "coverage_vs_views.json").read_text())["view_spaces"]
    methods = json.loads((tmp_path / "plots" / "methods.json").read_text())["view_spaces"]
    stages = json.loads((tmp_path / "plots" / "stage_seconds.json").read_text())["view_spaces"]
    for space in ("hemisphere", "sphere"):
        rows = [c for c in cases if c["view_space"] == space]
        assert cov[space]["nbv_method"] == "nbv_20"
        assert cov[space]["nbv_curves"] == [c["coverage_curve"] for c in rows if c["method"] == "nbv_20"]
        assert cov[space]["nbv_mean"] == result["summary"][space]["nbv_curve"]
        assert cov[space]["tpvp"] == [[c["views"], c["coverage"]] for c in rows if c["method"] == "tpvp"]
        assert cov[space]["oracle"] == [[c["views"], c["coverage"]] for c in rows if c["method"] == "oracle"]
        assert list(methods[space]) == ["tpvp", "nbv_20", "oracle"]
        assert methods[space]["tpvp"]["views"] == [c["views"] for c in rows if c["method"] == "tpvp"]
        assert methods[space]["oracle"]["coverage"] == [100.0] * 3
        assert stages[space] == {"tpvp": result["summary"][space]["tpvp"]["stage_seconds_p50"]}


def test_bench_charts_need_cases(tmp_path):
    with pytest.raises(ValueError, match="result: needs 'cases' and 'summary'"):
        bench_charts({"cases": []}, tmp_path)


def _season() -> dict:
    rows = []
    for plant, rot in (("p-tomato-0", 0.0), ("p-tomato-45", 45.0)):
        for cycle in (1, 2, 3):
            rows.append(dict(plant_id=plant, series="tomato", rotation=rot, cycle=cycle, kind="first" if cycle == 1 else "planned",
                             status="ok", views=5 + cycle, coverage=0.95 + 0.01 * cycle, movement=2.0 + 0.1 * cycle))
    rows.append(dict(plant_id="p-tomato-45", series="tomato", rotation=45.0, cycle=4, kind="planned",
                     status="failed", views=0, coverage=None, movement=None))
    return {"options": {"view_space": "hemisphere"}, "cycles": rows}


def test_season_chart_draws_the_ok_cycles(tmp_path):
    report = _season()
    written = season_charts(report, tmp_path)
    assert sorted(p.name for p in written) == ["season.json", "season.png", "season.svg"]
    _check_png(tmp_path / "season.png")
    _check_svg(tmp_path / "season.svg")
    data = json.loads((tmp_path / "season.json").read_text())["plants"]
    assert list(data) == ["p-tomato-0", "p-tomato-45"]
    for plant, d in data.items():
        ok = [r for r in report["cycles"] if r["plant_id"] == plant and r["status"] == "ok"]
        assert d == {k: [r[k] for r in ok] for k in ("cycle", "kind", "coverage", "views", "movement")}


def test_season_chart_needs_a_successful_cycle(tmp_path):
    with pytest.raises(ValueError, match="report: no successful cycles"):
        season_charts({"cycles": [{"status": "failed"}]}, tmp_path)


def test_chart_titles_say_what_was_run(tmp_path):
    import re

    bench_charts(_bench_result(), tmp_path)
    svg = (tmp_path / "coverage_vs_views.svg").read_text()
    assert re.search(r"<!-- Coverage against views: 3 cases per view space, profile fine -->", svg)
