"""The simulated scanner end to end: two cycles of the bundled tomato against a real server."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import tpvp_client as tc
from tpvp_scanner.season_report import format_table, summarise, to_markdown, write_outputs
from tpvp_scanner.simulate import CycleResult, SimulationOptions, oracle_equal_views, simulate, series_frame
from tpvp.data.series import bundled_series, normalising_similarity

OPTIONS = SimulationOptions(max_cycles=2, first_cycle_views=6)


@pytest.fixture(scope="module")
def tomato():
    return next(s for s in bundled_series() if s.name == "tomato")


def test_one_similarity_for_the_whole_series(tomato):
    sim = series_frame(tomato)
    last = normalising_similarity(tomato.frames[-1].load())
    assert sim.scale == pytest.approx(last.scale) and np.allclose(sim.origin, last.origin)
    raw = tomato.frames[0].load()
    np.testing.assert_allclose(sim.apply(raw), (raw - last.origin) * last.scale)
    grown = sim.apply(tomato.frames[-1].load())
    assert np.linalg.norm(grown, axis=1).max() == pytest.approx(0.12)
    # normalising each pair on its own would move the frame between cycles
    assert normalising_similarity(raw).scale != pytest.approx(sim.scale, rel=1e-3)


@pytest.mark.slow
def test_two_cycles_over_http(client, tomato, tmp_path):
    report = simulate(client, [tomato], OPTIONS)
    rows = report.cycles
    assert [r.status for r in rows] == ["ok", "ok"], [r.error for r in rows]
    first, planned = rows
    assert (first.kind, planned.kind) == ("first", "planned")
    # first cycle: initial view then NBVs within the budget, all distinct
    assert 2 <= first.views <= OPTIONS.first_cycle_views and len(set(first.view_ids)) == first.views
    assert first.view_ids[0] == "17"
    # planned cycle: initial + NBV + at least one planned view, distinct, a plan that covers well
    assert planned.views >= 3 and len(set(planned.view_ids)) == planned.views
    assert planned.view_ids[0] == "17"
    for r in rows:
        assert 0.5 < r.coverage <= 1.0 and r.movement > 0 and r.movement >= r.movement_euclidean - 1e-9
    assert planned.coverage > 0.9
    assert 0 < planned.registration_chamfer_mm <= planned.registration_chamfer_before_mm
    assert planned.planner_seconds > 0 and planned.solver_status
    # the equal-coverage oracle: never more views than the cycle took to see as much
    assert first.oracle_equal_views != first.oracle_equal_views  # NaN: first cycles have none
    assert 2 <= planned.oracle_equal_views <= planned.views
    # each cycle's scan, fused by the service, became the prior: one version per cycle
    versions = client.list_versions(first.plant_id)
    assert [v.point_count for v in versions] == [first.fused_points, planned.fused_points]
    assert [v.label for v in versions] == ["cycle 1 03-05", "cycle 2 03-06"]
    scans = client.list_scans(first.plant_id)
    assert [s.frame_count for s in scans.data] == [planned.views, first.views]  # newest first
    assert [f.view_id for f in scans.data[0].frames] == list(planned.view_ids)
    for r in rows:  # the fused model lies on the true plant, ideal sensing: well under a millimetre
        assert 0 < r.prior_to_truth_mm < 1.0 and r.fused_points > 100
        assert r.fusion_thickness_mm < 0.5 and r.pose_correction_mm < 1.0

    write_outputs(report, json_path=tmp_path / "r.json", markdown_path=tmp_path / "r.md")
    data = json.loads((tmp_path / "r.json").read_text())
    assert [c["views"] for c in data["cycles"]] == [first.views, planned.views]
    assert data["summary"]["planned"]["cycles"] == 1 and data["summary"]["failed"] == 0
    assert data["summary"]["views_ratio_to_oracle_equal"] == pytest.approx(planned.views / planned.oracle_equal_views)
    md = (tmp_path / "r.md").read_text()
    assert md.count("\n| tomato |") == 2 and f"{planned.coverage * 100:.2f}" in md
    assert "03-06" in format_table(rows)


class FailingPlans(tc.Client):
    """A client whose plan calls fail as an overloaded server's would."""

    def plan(self, *args, **kwargs):
        raise tc.UnavailableError(503, "queue_full", "all planning slots are busy")


@pytest.mark.slow
def test_a_failed_cycle_is_reported_and_the_next_plant_goes_on(service, tomato):
    maize = next(s for s in bundled_series() if s.name == "maize")
    options = SimulationOptions(max_cycles=2, first_cycle_views=3)
    with FailingPlans(service.base_url, api_key=service.api_key, timeout=300) as c:
        report = simulate(c, [tomato, maize], options)
    by_series = {}
    for r in report.cycles:
        by_series.setdefault(r.series, []).append(r)
    for name in ("tomato", "maize"):  # each plant: cycle 1 ok, cycle 2 failed and reported
        assert [r.status for r in by_series[name]] == ["ok", "failed"]
        assert "queue_full" in by_series[name][1].error
    assert summarise(report.cycles)["failed"] == 2
    assert "FAILED" in to_markdown(report)


@pytest.mark.slow
def test_demo_command(tmp_path, live_pids_with):
    data_dir = tmp_path / "demo-data"
    out = subprocess.run(
        [sys.executable, "-m", "tpvp.cli", "demo", "--cycles", "2", "--first-cycle-views", "4", "--quiet",
         "--json", str(tmp_path / "demo.json"), "--keep-data", str(data_dir)],
        capture_output=True, text=True, timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    # the service and its planning processes (TPVP_DATA_DIR in their environment) are gone
    assert live_pids_with(f"TPVP_DATA_DIR={data_dir}\0") == []
    assert "coverage %" in out.stdout and "03-06" in out.stdout
    data = json.loads((tmp_path / "demo.json").read_text())
    assert [c["status"] for c in data["cycles"]] == ["ok", "ok"]
    assert data["server"].startswith("http://127.0.0.1:")


def test_bad_options_raise():
    with pytest.raises(ValueError, match="view_space"):
        SimulationOptions(view_space="cube")
    with pytest.raises(ValueError, match="first_cycle_views"):
        SimulationOptions(first_cycle_views=1)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="replans must be an integer >= 0"):
            SimulationOptions(replans=bad)
    with pytest.raises(ValueError, match="not in view space"):
        SimulationOptions(initial_view="99").initial_view_id(SimulationOptions().build_view_space())


@pytest.mark.slow
def test_season_report_pages_and_chart(tomato, tmp_path):
    from browser_testlib import chromium_or_skip, open_page

    from tpvp_scanner.season_report import cycle_page_name, write_report
    from tpvp.viewer import PLOTLY_JS_NAME

    out = tmp_path / "report"
    out.mkdir()
    with tc.Client.in_process() as c:
        report = simulate(c, [tomato], OPTIONS, report=out)
    first, planned = report.cycles
    written = write_report(report, out)
    assert sorted(p.name for p in written) == sorted([PLOTLY_JS_NAME, "season.png", "season.svg", "season.json",
                                                      "index.html"])
    pages = [cycle_page_name(r.plant_id, r.cycle) for r in report.cycles]
    assert sorted(p.name for p in out.glob("*-cycle*.html")) == sorted(pages)
    index = (out / "index.html").read_text()
    assert [f'<a href="{p}">' in index for p in pages] == [True, True]
    season = json.loads((out / "season.json").read_text())["plants"][first.plant_id]
    assert season == {"cycle": [1, 2], "kind": ["first", "planned"], "coverage": [first.coverage, planned.coverage],
                      "views": [first.views, planned.views], "movement": [first.movement, planned.movement]}

    browser = chromium_or_skip()
    try:
        for row, name in zip(report.cycles, pages):
            with open_page(browser, (out / name).as_uri()) as page:
                assert page.requests == [(out / name).as_uri(), (out / PLOTLY_JS_NAME).as_uri()]
                traces = page.traces()
                assert len(traces["candidate views"]["text"]) == 32
                visited = traces["initial + next-best views: labels"]["text"]
                if row.kind == "first":  # next-best views only, nothing planned
                    assert visited == ["init"] + ["NBV"] * (row.views - 1)
                    assert "planned views (path order): labels" not in traces
                else:  # initial view + NBV, then the plan in path order
                    assert visited == ["init", "NBV"]
                    numbers = traces["planned views (path order): labels"]["text"]  # the first plan
                    assert numbers == [str(k) for k in range(1, row.views - row.replan_views - 1)]
                    assert {"prior P (previous cycle)", "warped prior P~", "observation Q"} <= set(traces)
    finally:
        browser.close()


class Recording(tc.Client):
    """An in-process client that keeps every registration's observation size and every plan's
    ``visited`` and answer."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.registered: list[int] = []
        self.plans: list[tuple[list[str], object]] = []
        self.configs: list[object] = []

    def register(self, plant_id, observation=None, **kwargs):
        """Records the observation's size: its points, or a scan's frames."""
        scan_id = kwargs.get("scan_id")
        self.registered.append(len(observation) if scan_id is None else self.get_scan(plant_id, scan_id).frame_count)
        return super().register(plant_id, observation, **kwargs)

    def plan(self, plant_id, view_space, **kwargs):
        answer = super().plan(plant_id, view_space, **kwargs)
        self.plans.append((list(kwargs["visited"]), answer))
        self.configs.append(kwargs.get("config"))
        return answer


def _planned_cycle(replans, profile="fine", first_cycle_views=4, **more):
    tomato = next(s for s in bundled_series() if s.name == "tomato")
    options = SimulationOptions(max_cycles=2, first_cycle_views=first_cycle_views, replans=replans, profile=profile,
                                **more)
    with Recording.in_process() as c:
        first, planned = simulate(c, [tomato], options).cycles
        assert (first.status, planned.status) == ("ok", "ok"), planned.error
        return planned, c


@pytest.mark.slow
def test_replans_zero_is_one_plan_per_cycle_and_a_replan_scans_what_it_adds():
    """With ``replans=0`` a planned cycle registers and plans once (the flow before the loop); with
    ``replans=2`` the cycle starts the same (same seeds), then re-registers all its scans, plans
    with every scanned view visited and scans exactly the views that plan adds, in path order."""
    once, c0 = _planned_cycle(0, first_cycle_views=3)  # a prior of three views: the re-plan finds more
    assert (len(c0.registered), len(c0.plans)) == (1, 1)
    assert (once.replans, once.replan_views, once.coverage) == (0, 0, once.coverage_before_replan)
    assert once.predicted_coverage == once.first_predicted_coverage == c0.plans[0][1].predicted_coverage

    looped, c2 = _planned_cycle(2, first_cycle_views=3)
    # the first plan is scanned whole (its set: the path's order comes from a time-limited routing
    # search) before the first re-plan; the two runs are not compared view for view, as the fused
    # observations may differ in their last bits from one process state to the next
    first_visited, first_plan = c2.plans[0]
    first = len(first_visited) + len(set(first_plan.view_ids) - set(first_visited))
    assert looped.view_ids[:2] == tuple(first_visited) == once.view_ids[:2]
    assert set(looped.view_ids[:first]) == set(first_visited) | set(first_plan.view_ids)
    assert 1 <= looped.replans <= 2 and len(c2.plans) == 1 + looped.replans
    # in this seeded case the first re-plan adds views: surface the planned views found
    visited, replan = c2.plans[1]
    added = [v for v in replan.path.order if v in set(replan.view_ids) - set(visited)]
    assert visited == list(looped.view_ids[:first]) and len(added) > 0
    assert looped.view_ids[first: first + len(added)] == tuple(added)
    assert looped.replan_views == looped.views - first > 0 and len(set(looped.view_ids)) == looped.views
    assert c2.registered[1] > c2.registered[0]  # the re-plan's observation: all the cycle's scans
    assert looped.coverage >= looped.coverage_before_replan  # more scans never see less
    assert looped.predicted_coverage == c2.plans[-1][1].predicted_coverage
    if looped.replans == 2:  # a second re-plan starts from every view scanned so far
        assert c2.plans[2][0] == list(looped.view_ids[: first + len(added)])


@pytest.mark.slow
def test_closed_loop_profile_captures_replan_after_views_then_plans_again():
    """Profile ``closed_loop``: the cycle captures the first ``replan_after`` views of each plan,
    then registers every scan and plans again with them visited, until a plan is captured whole."""
    cycle, c = _planned_cycle(0, profile="closed_loop")
    assert cycle.midway_plans == len(c.plans) - 1 >= 1 and len(c.registered) == len(c.plans)
    scanned = list(c.plans[0][0])
    for (visited, plan), (next_visited, _) in zip(c.plans, c.plans[1:]):
        assert visited == scanned and plan.replan_after is not None
        new = [v for v in plan.path.order if v not in set(visited)]
        scanned += new[:plan.replan_after]
        assert next_visited == scanned
    visited, last = c.plans[-1]
    assert last.replan_after is None
    scanned += [v for v in last.path.order if v not in set(visited)]
    assert list(cycle.view_ids) == scanned and len(set(scanned)) == cycle.views
    assert c.registered == sorted(c.registered) and c.registered[-1] > c.registered[0]


@pytest.mark.slow
def test_redundancy_reaches_the_planner_and_the_ceiling_bounds_the_expected_coverage():
    """``redundancy`` is sent as the planner's ``setcover.redundancy`` on every plan; each cycle
    reports the expected coverage of its views and of every view under the scanner's dropout."""
    plain, _ = _planned_cycle(0)
    assert plain.coverage_ceiling == 1.0 and plain.expected_coverage == pytest.approx(plain.coverage)
    cycle, c = _planned_cycle(1, redundancy=2, dropout=0.2)
    assert c.configs and all(cfg == {"profile": "fine", "setcover": {"redundancy": 2}} for cfg in c.configs)
    assert cycle.expected_coverage <= cycle.coverage_ceiling < 1.0
    # the redundant plan asks for at least as many views as the plain one on the same approximation
    assert len(c.plans[0][1].view_ids) >= len(_planned_cycle(0, dropout=0.2)[1].plans[0][1].view_ids)


@pytest.mark.parametrize("argv, message", [
    (["--redundancy", "4"], "redundancy must be an integer in [1, 3], got 4"),
    (["--replans", "-1"], "replans must be an integer >= 0, got -1"),
    (["--replans", "-1", "--row", "2"], "replans must be an integer >= 0, got -1"),
    (["--start", "0"], "--start must be a frame number >= 1, got 0"),
    (["--start", "2", "--row", "2"], "--start applies to single plants; a row's season starts at every series' first frame"),
    (["--sensor", "realistic", "--row", "2"], "a row's season is scanned with the points sensor"),
    (["--sensor", "points", "--fusion", "tsdf"], "the points sensor returns no depth images to fuse: use fusion 'union' with it"),
])
def test_replans_flag_is_validated(argv, message, capsys):
    from tpvp.cli import main

    assert main(["simulate", "--in-process", "--cycles", "1", *argv]) == 2
    assert capsys.readouterr().err.strip().endswith(message)


def test_a_season_can_start_at_a_later_frame_of_its_series():
    tomato = next(s for s in bundled_series() if s.name == "tomato")
    options = SimulationOptions(max_cycles=1, start_frame=1, first_cycle_views=3)
    with tc.Client.in_process() as c:
        (row,) = simulate(c, [tomato], options).cycles
    assert (row.cycle, row.frame, row.kind, row.status) == (1, tomato.frames[1].name, "first", "ok")
    with tc.Client.in_process() as c:
        (failed,) = simulate(c, [tomato], SimulationOptions(start_frame=3 + len(tomato.frames))).cycles
    assert failed.status == "failed" and f"has {len(tomato.frames)} frames" in failed.error


def test_the_equal_coverage_oracle_is_the_fewest_views_from_the_initial_one():
    """Six voxels, five views: the initial view sees two; one view sees the other four, two
    others two each. Whole coverage takes the initial view and the one; two thirds, the initial
    and any view of two; a third, the initial view alone."""
    from tpvp.viewspace import hemisphere

    space = hemisphere(n=5)
    visibility = np.array([[1, 1, 0, 0, 0, 0], [0, 0, 1, 1, 0, 0], [0, 0, 0, 0, 1, 1], [0, 0, 1, 1, 1, 1],
                           [0, 0, 0, 0, 0, 1]], dtype=bool)
    first = space[0].id
    assert oracle_equal_views(visibility, space, first, 1.0) == 2
    assert oracle_equal_views(visibility, space, first, 4 / 6) == 2
    assert oracle_equal_views(visibility, space, first, 2 / 6) == 1
    assert oracle_equal_views(visibility[[1, 2, 0, 3, 4]], space, space[2].id, 1.0) == 2  # wherever it is
    # the season's ratio: the mean over planned cycles of views / oracle views
    rows = [CycleResult("p", "s", 0.0, 1, "a", "first", "ok", views=5, coverage=1.0),
            CycleResult("p", "s", 0.0, 2, "b", "planned", "ok", views=6, coverage=0.99, oracle_equal_views=4.0),
            CycleResult("p", "s", 0.0, 3, "c", "planned", "ok", views=9, coverage=0.99, oracle_equal_views=6.0)]
    summary = summarise(rows)
    assert summary["views_ratio_to_oracle_equal"] == pytest.approx((6 / 4 + 9 / 6) / 2)
    assert summary["planned"]["oracle_equal_views"] == 5.0 and summary["planned"]["views_ratio_to_oracle_equal_max"] == 1.5
    assert "views_ratio_to_oracle_equal" not in summary["first"]


def test_deterministic_seasons_send_the_reproducible_solver_settings():
    from tpvp.cycle import config_with_overrides
    from tpvp_scanner.simulate import planner_config

    assert planner_config("fine", None) == {"profile": "fine"}
    config = planner_config("fine", 2, deterministic=True)
    assert config == {"profile": "fine", "setcover": {"redundancy": 2, "deterministic": True, "num_workers": 1},
                      "path": {"deterministic": True}}
    assert SimulationOptions(deterministic=True).planner_config() == planner_config("fine", None, True)
    resolved = config_with_overrides(config)
    assert resolved.setcover.deterministic and resolved.setcover.num_workers == 1 and resolved.path.deterministic


def test_demo_plans_deterministically_unless_told_otherwise():
    import argparse

    from tpvp_scanner.cli import _options, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    assert _options(parser.parse_args(["demo"])).deterministic
    assert not _options(parser.parse_args(["demo", "--no-deterministic"])).deterministic
    assert not _options(parser.parse_args(["simulate"])).deterministic
    assert _options(parser.parse_args(["simulate", "--deterministic"])).deterministic
