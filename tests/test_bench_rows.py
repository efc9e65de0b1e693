"""The row benchmark's summary (tpvp.bench.rows.summarise) on hand-made cases."""

import numpy as np
import pytest

from tpvp.bench.rows import row_spacing, summarise
from tpvp.bench.rows_report import format_table


def _case(plants, coverage, views, movement, seconds):
    return {"plants": plants, "spacing": 0.2, "methods": {"row": {
        "coverage": coverage, "views": views, "movement": movement, "plan_seconds": seconds,
        "cpu_seconds": 2 * seconds, "stage_seconds": {"total": seconds}}}}


def test_summary_is_per_row_size_and_method_in_the_issue_format():
    cases = [_case(3, [99.0, 100.0, 98.0], 10, 2.0, 4.0), _case(3, [100.0, 97.0, 100.0], 12, 3.0, 6.0),
             _case(3, [100.0, 100.0, 100.0], 14, 4.0, 9.0), _case(5, [96.0] * 5, 20, 5.0, 8.0)]
    summary = summarise(cases)
    assert set(summary) == {"3", "5"} and set(summary["3"]) == {"row"}
    three = summary["3"]["row"]
    assert three["coverage_mean"] == pytest.approx((99.0 + 99.0 + 100.0) / 3)
    assert three["coverage_min"] == 97.0
    assert three["views"] == 12.0 and three["movement"] == 3.0 and three["plan_seconds_p50"] == 6.0
    assert three["cpu_seconds_p50"] == 12.0
    assert summary["5"]["row"] == {"coverage_mean": 96.0, "coverage_min": 96.0, "views": 20.0,
                                   "movement": 5.0, "plan_seconds_p50": 8.0, "cpu_seconds_p50": 16.0}
    text = format_table({"cases": cases[:1], "summary": summary,
                         "meta": {"candidates": 1000, "profile": "fine", "wall_seconds": 1.0, "cpu_seconds": 3.0,
                                  "machine": "m"}})
    assert "     3 row             99.33     97.00   12.0       3.00       6.00     12.00" in text
    assert "1000 candidates, profile fine, spacing 0.200 m; wall 1 s, CPU 3 s on m" in text


class _Pair:
    def __init__(self, xs, label="p"):
        self.prior = np.array([[x, 0.0, 0.0] for x in xs])
        self.current = self.prior + [0.01, 0.0, 0.0]
        self.label = label


def test_default_spacing_puts_neighbours_edge_to_edge_with_the_gap():
    # Plant a reaches x = 0.11 (its current), plant b starts at x = -0.05: a-b needs 0.16 + gap;
    # b reaches 0.06, a starts at -0.1: b-a needs 0.16 too; a third plant is a again.
    a, b = _Pair([-0.1, 0.1]), _Pair([-0.05, 0.05])
    assert row_spacing([a, b], 3, gap=0.02) == pytest.approx(0.18)
    assert row_spacing([a, b], 2, gap=0.0) == pytest.approx(0.16)
    assert row_spacing([a], 1) == 0.0


@pytest.mark.parametrize("option, value, message", [
    ("spacing", -0.1, "--spacing must be a positive number of metres, got -0.1"),
    ("spacing", float("nan"), "--spacing must be a positive number of metres"),
    ("row_target", 1.5, r"--row-target must lie in \(0, 1\], got 1.5"),
    ("plant_target", 0.0, r"--plant-target must lie in \(0, 1\], got 0.0"),
])
def test_bad_spacing_or_row_target_is_refused_before_any_work(option, value, message):
    import argparse

    from tpvp.bench.rows import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--quick"])
    setattr(args, option, value)
    with pytest.raises(ValueError, match=message):
        run(args)


class _Space:
    ids = ("init", "a", "b", "c")

    def indices(self, ids):
        return [self.ids.index(i) for i in ids]


def test_row_equal_takes_the_lowest_target_that_reaches_per_plant_coverage(monkeypatch):
    import scipy.sparse as sp

    import tpvp.bench.rows as rows

    # plant 0: voxels 0-3, plant 1: voxels 4-7; "init" sees voxel 0
    vis = np.zeros((4, 8), dtype=bool)
    vis[0, 0] = True
    vis[1, 0:2] = True
    vis[2, 2:6] = True
    vis[3, 6:8] = True
    owner = np.array([0] * 4 + [1] * 4)
    asked = []

    def fake_row(plants, space, scanner, initial, observation, config, visibility, owner, budget, row_target=None):
        asked.append(row_target)
        views = ["a"] if row_target < 0.99 else ["a", "b"] if row_target < 0.995 else ["a", "b", "c"]
        return views, 1.0, {"total": 1.0}

    monkeypatch.setattr(rows, "_row", fake_row)
    # per_plant reached 100 and 75 %: ["a", "b"] gives 100 / 50 (mean 75 < 87.5), ["a", "b", "c"] 100 / 100
    views, seconds, stages, extra = rows._row_equal([None, None], _Space(), ["init"], None, None, sp.csr_matrix(vis),
                                                    owner, [100.0, 75.0])
    assert views == ["a", "b", "c"] and extra == {"target": 0.995, "plans": rows.EQUAL_TARGETS.index(0.995) + 1}
    assert asked == list(rows.EQUAL_TARGETS[:rows.EQUAL_TARGETS.index(0.995) + 1])


def test_row_equal_needs_per_plant_first():
    from tpvp.bench.rows import run_case

    with pytest.raises(ValueError, match="row_equal compares with per_plant: run per_plant before it"):
        run_case([_Pair([-0.1, 0.1])], 2, methods=["row", "row_equal"])


def test_row_replan_plans_again_from_every_scan_without_inflation(monkeypatch):
    import tpvp.bench.rows as rows
    from tpvp.cycle import get_profile

    calls = []

    class _Plan:
        def __init__(self, ids, total):
            self.view_ids, self.stage_seconds = ids, {"total": total, "setcover": total / 2}

    def fake_plan_row(plants, observation, space, *, visited, config, current_view=None):
        calls.append((len(observation), list(visited), current_view, config.planner.inflate, config.target_coverage))
        return _Plan(["a", "b"], 2.0) if len(calls) == 1 else _Plan(["c", "a"], 1.0)

    class _Scanner:
        def capture(self, view):
            class _Scan:
                points = np.zeros((10, 3))
            return _Scan()

    class _Views:
        def get(self, view_id):
            return view_id

    monkeypatch.setattr(rows, "plan_row", fake_plan_row)
    views, seconds, stages = rows._row_replan(None, _Views(), _Scanner(), ["i1", "i2"], np.zeros((5, 3)),
                                              get_profile("fine"), None, None, 0)
    # both plans at the row's own target (0.998 per plant)
    assert calls == [(5, ["i1", "i2"], None, True, 0.998), (25, ["i1", "i2", "a", "b"], "b", False, 0.998)]
    assert views == ["a", "b", "c"] and seconds == 3.0 and stages == {"total": 3.0, "setcover": 1.5}


def test_the_plant_target_goes_to_per_plant_only_and_the_seed_to_the_case(monkeypatch):
    from types import SimpleNamespace

    import scipy.sparse as sp

    import tpvp.bench.rows as rows

    class _Views(_Space):
        def __len__(self):
            return len(self.ids)

        def get(self, view_id):
            return SimpleNamespace(position=np.zeros(3))

    scanner = SimpleNamespace(ground_truth=SimpleNamespace(centers=np.zeros((2, 3))),
                              visibility=lambda space: sp.csr_matrix(np.eye(4, 2, dtype=bool)))
    case = ([SimpleNamespace(id="p")], [np.zeros((1, 3))], _Views(), scanner, ["init"], np.zeros((1, 3)))
    seeds = []
    monkeypatch.setattr(rows, "row_case", lambda *a, **k: (seeds.append(k["seed"]), case)[1])
    seen = {}

    def fake(name):
        def method(plants, space, scanner, initial, observation, config, *rest, row_target=None):
            seen[name] = (config.setcover.target_coverage, row_target)
            return ["a"], 1.0, {"total": 1.0}
        return method

    monkeypatch.setattr(rows, "_METHODS", {"row": fake("row"), "per_plant": fake("per_plant")})
    rows.run_case([None], 1, methods=["row", "per_plant"], spacing=0.1, row_target=0.97, plant_target=0.9, seed=3)
    assert seen == {"row": (0.995, 0.97), "per_plant": (0.9, 0.97)}
    rows.run_case([None], 1, methods=["row", "per_plant"], spacing=0.1)
    assert seen == {"row": (0.995, None), "per_plant": (0.995, None)}
    assert seeds == [3, 0]  # the candidates' sample seed reaches the case
