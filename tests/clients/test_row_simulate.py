"""``tpvp simulate --row``: a row of real plant series, scanned together, over HTTP and in-process."""

from __future__ import annotations

import json

import numpy as np
import pytest

import tpvp_client as tc
from tpvp_scanner.row_simulate import QUICK, RowSimulationOptions, simulate_row
from tpvp_scanner.season_report import format_row_table
from tpvp.cli import main
from tpvp.data.series import bundled_series

QUICK_OPTIONS = RowSimulationOptions(plants=2, n_views=QUICK["n_views"], max_cycles=2, first_cycle_views=4,
                                     profile="paper")


def test_options_refuse_what_cannot_run():
    with pytest.raises(ValueError, match="plants must be >= 1"):
        RowSimulationOptions(plants=0)
    with pytest.raises(ValueError, match="spacing must be a positive number"):
        RowSimulationOptions(spacing=0.0)
    with pytest.raises(ValueError, match="first_cycle_views must be >= the 3 initial views"):
        RowSimulationOptions(plants=3, first_cycle_views=2)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="replans must be an integer >= 0"):
            RowSimulationOptions(replans=bad)


@pytest.mark.slow
def test_a_quick_row_season_in_process():
    client = tc.Client.in_process()
    report = simulate_row(client, bundled_series(), QUICK_OPTIONS, token="t0")
    first, planned = report.cycles
    assert [c.status for c in report.cycles] == ["ok", "ok"], [c.error for c in report.cycles]
    assert (first.kind, planned.kind) == ("first", "planned")
    assert report.series == ("maize", "tomato") and report.candidates == QUICK["n_views"]
    # first cycle: one initial view per plant and next-best views within the budget, all distinct
    assert 2 <= first.views <= 4 and len(set(first.view_ids)) == first.views
    # planned cycle: the same initial views, the row's NBV, then the row plan's and the re-plan's
    # views (distinct, new)
    assert planned.view_ids[:2] == first.view_ids[:2] and planned.view_ids[2] == planned.nbv_view
    assert len(set(planned.view_ids)) == planned.views > 3
    assert len(planned.predicted) == len(planned.coverage) == 2 and planned.solver_status
    assert planned.replans == 1 and planned.views - planned.replan_views > 3
    # a re-plan adds views and never loses coverage
    assert all(a >= b for a, b in zip(planned.coverage, planned.coverage_before_replan))
    # the plan covers every plant of the row nearly fully (measured against the ground truth)
    assert min(planned.coverage) > 0.95, planned.coverage
    # each plant's share of the fused scans became its prior, one version per cycle
    for plant_id in report.plant_ids:
        assert [v.label for v in client.list_versions(plant_id)] == ["cycle 1", "cycle 2"]
    table = format_row_table(report)
    assert "predicted % per plant" in table and "failed cycles 0" in table


@pytest.mark.slow
def test_no_replans_is_one_row_plan_after_the_rows_next_best_view():
    client = tc.Client.in_process()
    once = simulate_row(client, bundled_series(), RowSimulationOptions(
        plants=2, n_views=QUICK["n_views"], max_cycles=2, first_cycle_views=4, profile="paper", replans=0), token="t1")
    planned = once.cycles[1]
    assert planned.status == "ok", planned.error
    assert (planned.replans, planned.replan_views) == (0, 0)
    assert planned.coverage == planned.coverage_before_replan
    # the row's NBV follows the initial views, then the plan's views
    assert planned.view_ids[2] == planned.nbv_view and planned.nbv_view not in planned.view_ids[:2]
    assert len(client.list_row_plans().data) == 1


@pytest.mark.slow
def test_the_cli_runs_a_quick_row_over_http(service, tmp_path, capsys):
    out = tmp_path / "row.json"
    code = main(["simulate", "--row", "2", "--quick", "--server", service.base_url, "--api-key", service.api_key,
                 "--quiet", "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    report = json.loads(out.read_text())
    assert [c["kind"] for c in report["cycles"]] == ["first", "planned"]
    assert report["options"]["n_views"] == QUICK["n_views"] and report["options"]["profile"] == "paper"
    assert report["server"] == service.base_url
    planned = report["cycles"][1]
    assert len(planned["coverage"]) == 2 and np.min(planned["coverage"]) > 0.95
    assert "row of 2 plants" in printed
    # the row plan was stored by the service
    with tc.Client(service.base_url, api_key=service.api_key) as client:
        assert client.list_row_plans().count >= 1


def test_outputs_a_row_cannot_write_are_refused(tmp_path, capsys):
    assert main(["simulate", "--row", "2", "--in-process", "--report", str(tmp_path)]) == 2
    assert "tpvp simulate: error: --report does not apply to --row (use --json)" in capsys.readouterr().err


def test_row_flags_without_a_row_are_refused(capsys):
    assert main(["simulate", "--in-process", "--spacing", "0.3"]) == 2
    assert "tpvp simulate: error: --spacing applies to a row only: add --row N" in capsys.readouterr().err
