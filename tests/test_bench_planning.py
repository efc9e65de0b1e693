"""The quick planning benchmark end to end, with its numbers checked for sanity."""

import json
import re
from html import escape

import numpy as np
import pytest

from tpvp.bench import planning, planning_report


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    from tpvp.cli import main

    out = tmp_path_factory.mktemp("bench")
    code = main(["bench", "--quick", "--quiet", "--json", str(out / "r.json"),
                 "--markdown", str(out / "r.md"), "--plots", str(out / "plots")])
    assert code == 0
    return out


@pytest.mark.slow
def test_quick_benchmark_json_shape_and_sanity(quick):
    result = json.loads((quick / "r.json").read_text())
    assert set(result) >= {"cases", "summary", "targets", "meta"}
    assert set(result["summary"]) == {"hemisphere", "sphere"}
    sizes = {"hemisphere": 32, "sphere": 63}
    for space, methods in result["summary"].items():
        assert set(planning.METHODS) <= set(methods)
        for name in planning.METHODS:
            m = methods[name]
            assert m["n"] >= 1
            assert 0.0 <= m["coverage"] <= 100.0 and m["movement"] >= 0.0
            assert m["movement_sphere"] >= m["movement_euclidean"] - 1e-9
            assert 1 <= m["views"] <= sizes[space]
        assert methods["all_views"]["views"] == sizes[space]
        assert methods["all_views"]["coverage"] == pytest.approx(100.0)
        assert methods["oracle"]["coverage"] == pytest.approx(100.0)
        assert methods["oracle"]["views"] <= sizes[space]
        for k in planning.NBV_BUDGETS:
            assert methods[f"nbv_{k}"]["views"] == k
        nbv = [methods[f"nbv_{k}"]["coverage"] for k in planning.NBV_BUDGETS]
        assert nbv == sorted(nbv)  # more views never see less
        tp = methods["tpvp"]
        assert tp["views"] >= 2  # initial view + next-best view at least
        assert tp["coverage"] > methods["nbv_5"]["coverage"]
        assert tp["plan_seconds_p50"] > 0
        assert set(tp["stage_seconds_p50"]) == {"registration", "inflation", "visibility",
                                                "setcover", "path", "total"}


@pytest.mark.slow
def test_quick_benchmark_cases_are_consistent(quick):
    result = json.loads((quick / "r.json").read_text())
    cases = result["cases"]
    for rec in cases:
        assert rec["views"] == len(rec["view_ids"]) == len(set(rec["view_ids"]))
        assert rec["view_ids"][0] == rec["initial_view"]
    # every method ran on the same cases
    keys = {}
    for rec in cases:
        keys.setdefault(rec["method"], set()).add((rec["view_space"], rec["pair"], rec["initial_view"]))
    assert len({frozenset(v) for v in keys.values()}) == 1
    # oracle_equal reaches at least tpvp's coverage in each case; proven optimal, it needs no
    # more views than tpvp (tpvp's own views reach that coverage)
    for rec in cases:
        if rec["method"] == "oracle_equal":
            tp = next(r for r in cases if r["method"] == "tpvp" and all(
                r[k] == rec[k] for k in ("view_space", "pair", "rotation_deg", "initial_view")))
            assert rec["target_coverage"] == pytest.approx(tp["coverage"], abs=1e-9)
            assert rec["coverage"] >= tp["coverage"] - 1e-9
            if rec["solver_status"] == "optimal":
                assert rec["views"] <= tp["views"]
                assert rec["views_lower_bound"] == rec["views"]
    # the closed loop starts like tpvp (initial view, the same next-best view), makes at least two
    # plans when its first plan has more than two views, and carries its own equal-coverage oracle
    for rec in cases:
        if rec["method"] == "tpvp_closed_loop":
            tp = next(r for r in cases if r["method"] == "tpvp" and all(
                r[k] == rec[k] for k in ("view_space", "pair", "rotation_deg", "initial_view")))
            assert rec["view_ids"][:2] == tp["view_ids"][:2]
            assert rec["plans"] >= 1 and rec["cycle_plan_seconds"] >= rec["plan_seconds"] > 0
            assert 1 <= rec["oracle_equal_views"] <= rec["views"]
    # the oracle is a lower bound on the views of any full-coverage method
    for rec in cases:
        if rec["method"] == "all_views":
            oracle = next(r for r in cases if r["method"] == "oracle" and r["pair"] == rec["pair"]
                          and r["view_space"] == rec["view_space"])
            assert oracle["views"] <= rec["views"]


@pytest.mark.slow
def test_quick_benchmark_writes_markdown_and_pictures(quick):
    from plotly.offline import get_plotlyjs

    text = (quick / "r.md").read_text()
    for name in planning.METHODS:
        assert f"| {name} |" in text
    assert "### targets" in text
    assert sorted(p.name for p in (quick / "plots").glob("plan_*.svg")) == ["plan_hemisphere.svg",
                                                                             "plan_sphere.svg"]
    # one 3D page per view space, of its first case (--page-case 1), and the charts of this run
    result = json.loads((quick / "r.json").read_text())
    coverage = json.loads((quick / "plots" / "coverage_vs_views.json").read_text())["view_spaces"]
    for space in ("hemisphere", "sphere"):
        rows = [r for r in result["cases"] if r["view_space"] == space]
        first = next(r for r in rows if r["method"] == "tpvp")
        html = (quick / "plots" / f"plan_{space}.html").read_text()
        assert escape(f"TPVP plan: {first['pair']}, rotation {first['rotation_deg']:g} deg, initial view "
                      f"{first['initial_view']}, {space}") in html
        assert f'<td>planned views</td><td class="v">{first["views"] - 2}</td>' in html
        # the CLI's files stay self-contained: plotly.js inlined, no script fetched
        assert get_plotlyjs()[:500] in html and re.search(r"<script[^>]*\bsrc=", html) is None
        assert coverage[space]["tpvp"] == [[r["views"], r["coverage"]] for r in rows if r["method"] == "tpvp"]
    for stem in ("coverage_vs_views", "methods", "stage_seconds"):
        assert (quick / "plots" / f"{stem}.png").stat().st_size > 10_000


def test_summary_and_targets_on_hand_made_records():
    def rec(method, views, coverage, secs=None):
        r = dict(view_space="sphere", pair="p", kind="k", rotation_deg=0.0, initial_view="8",
                 method=method, views=views, view_ids=[str(i) for i in range(views)],
                 coverage=coverage, movement=1.0, movement_sphere=1.0, movement_euclidean=0.9)
        if secs is not None:
            r["plan_seconds"] = secs
        return r

    records = [rec("tpvp", 10, 99.5, 0.5), rec("tpvp", 12, 98.5, 1.5), rec("oracle", 11, 100.0)]
    summary = planning.summarise(records)
    tp = summary["sphere"]["tpvp"]
    assert tp["views"] == 11 and tp["views_std"] == 1 and tp["coverage"] == pytest.approx(99.0)
    assert tp["plan_seconds_p50"] == pytest.approx(1.0)
    targets = {t["name"]: t for t in planning.check_targets({"summary": summary})}
    assert targets["coverage >= 99.0 %"]["met"]
    assert targets["views <= oracle + 1"]["met"]
    assert targets["planner p50 <= 1.0 s"]["met"]


def test_ratio_to_oracle_equal_is_the_mean_of_per_case_ratios():
    def rec(method, views, rotation, oracle=None):
        extra = {} if oracle is None else {"oracle_equal_views": oracle}
        return dict(view_space="sphere", pair="p", kind="k", rotation_deg=rotation, initial_view="8",
                    method=method, views=views, view_ids=[str(i) for i in range(views)], coverage=99.0,
                    movement=1.0, movement_sphere=1.0, movement_euclidean=0.9, **extra)

    loop = [dict(rec("tpvp_closed_loop", 9, 0.0, oracle=9), plans=3, cycle_plan_seconds=3.0, plan_seconds=1.0),
            dict(rec("tpvp_closed_loop", 11, 45.0, oracle=10), plans=2, cycle_plan_seconds=1.0, plan_seconds=0.5)]
    records = [rec("tpvp", 10, 0.0, oracle=8), rec("tpvp", 12, 45.0, oracle=12), rec("oracle_equal", 8, 0.0),
               rec("oracle_equal", 12, 45.0), *loop]
    summary = planning.summarise(records)
    tp = summary["sphere"]["tpvp"]
    # (10 / 8 + 12 / 12) / 2, not 22 / 20
    assert tp["views_ratio_to_oracle_equal"] == pytest.approx(1.125, abs=1e-12)
    assert tp["views_ratio_to_oracle_equal_max"] == pytest.approx(1.25, abs=1e-12)
    # the closed loop against its own oracle: (9 / 9 + 11 / 10) / 2
    cl = summary["sphere"]["tpvp_closed_loop"]
    assert cl["views_ratio_to_oracle_equal"] == pytest.approx(1.05, abs=1e-12)
    assert cl["plans_per_cycle"] == 2.5 and cl["cycle_plan_seconds_p50"] == 2.0
    targets = {t["name"]: t for t in planning.check_targets({"summary": summary})}
    assert not targets["views / oracle_equal views <= 1.10"]["met"]
    text = planning_report.markdown_report({"summary": summary, "meta": {"n_cases": 2, "wall_seconds": 1.0,
                                                                         "machine": "m"}, "targets": []})
    assert "| oracle_equal | 10.00 ± 2.00 |" in text
    assert "tpvp views / oracle_equal views (same coverage per case): mean 1.125, max 1.250" in text
    assert "tpvp_closed_loop views / oracle_equal views (same coverage per case): mean 1.050, max 1.100" in text
    assert "tpvp_closed_loop: 2.50 plans per cycle, plan s p50 per plan 0.75, per cycle 2.00" in text


def test_oracle_equal_reaches_the_given_coverage_with_the_fewest_views():
    import scipy.sparse as sp

    from tpvp import viewspace
    from tpvp.cycle import get_profile

    space = viewspace.hemisphere()
    init = space.get("8")
    vis = np.zeros((len(space), 100), dtype=bool)
    vis[space.index("8"), :50] = True           # the initial view: half the plant
    a, b, c = [i for i in range(len(space)) if i != space.index("8")][:3]
    vis[a, 50:80] = True
    vis[b, 80:100] = True
    vis[c, 50:90] = True
    config = get_profile("fine")
    # 90 % from the initial view and c alone; 100 % needs two more views (a and b, or c and b)
    views, extra = planning._oracle_views(sp.csr_matrix(vis), space, init, config, 1.0, target_coverage=0.9)
    assert [v.id for v in views] == ["8", space[c].id]
    assert extra["solver_status"] == "optimal" and extra["views_lower_bound"] == 2
    views, extra = planning._oracle_views(sp.csr_matrix(vis), space, init, config, 1.0)
    assert views[0].id == "8" and len(views) == 3 and space[b].id in {v.id for v in views[1:]}
    assert extra["solver_status"] == "optimal"


def test_oracle_equal_needs_tpvp_in_the_run():
    with pytest.raises(ValueError, match="'tpvp' must run too"):
        planning.run_benchmark([], planning.BenchSettings(methods=("oracle_equal",)))
