"""``tpvp bench registration --quick``: the JSON's structure and sanity (no hard-coded figures)."""

import argparse
import json
import math

import pytest

from tpvp.bench import registration as bench


def parse(argv):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


def test_grid_flags():
    assert bench._grid(parse(["--quick"])) == ((0.0,), {"oblique": "8"})
    rotations, initials = bench._grid(parse([]))
    assert rotations == (0.0, 45.0) and initials == {"near_horizontal": "17", "oblique": "8", "near_top": "21"}
    with pytest.raises(ValueError, match="initial-views"):
        bench._grid(parse(["--initial-views", "sideways"]))


@pytest.mark.slow
def test_quick_run_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "reg.json"
    assert bench.run(parse(["--quick", "--json", str(out)])) == 0
    report = json.loads(out.read_text())
    assert set(report) >= {"cases", "summary", "nbv"}
    methods = set(report["summary"])
    assert {"none", "rigid_icp", "ed", "ed_released"} <= methods <= set(bench.METHODS)
    for figures in report["summary"].values():
        assert {"chamfer_mm", "seconds_p50", "seconds_p90"} <= set(figures)
        assert math.isfinite(figures["chamfer_mm"]) and figures["chamfer_mm"] >= 0
        assert 0 <= figures["seconds_p50"] <= figures["seconds_p90"]
    assert set(report["nbv"]) == set(bench.NBV_CHOICES)
    assert report["cases"] and all(set(c["methods"]) == methods for c in report["cases"])
    for case in report["cases"]:
        assert case["nbv"]["prior_guided"]["view"] != "8"  # never the visited initial view
        assert case["nbv"]["information_gain"]["view"] != "8"
    # ed_choice is ed's warp, the rigid alignment or the prior itself, as it records
    assert "ed_choice" in methods
    for case in report["cases"]:
        picked = case["methods"]["ed_choice"]
        source = {"warp": "ed", "rigid": "rigid_icp", "none": "none"}[picked["alignment"]]
        assert picked["chamfer_mm"] == pytest.approx(case["methods"][source]["chamfer_mm"], abs=1e-9)
        assert set(picked["alignment_scores_mm"]) == {"none", "rigid", "warp"}
    assert report["summary"]["none"]["worse_than_none"] == 0
    # sanity: the default ED registration beats leaving the prior where it is
    assert report["summary"]["ed"]["chamfer_mm"] < report["summary"]["none"]["chamfer_mm"]
    printed = capsys.readouterr().out
    assert "chamfer mm" in printed and "initial_only" in printed
