"""``tpvp bench large-space``: the row of one plant over a Poisson-disk box, on a small space."""

import dataclasses
import json

import numpy as np
import pytest

from tpvp.bench.large_space import BOX_CLEARANCE, box_parameters, format_row, large_space_case, large_space_row
from tpvp.cli import main

pytestmark = pytest.mark.slow


def test_case_views_keep_clear_of_the_plant_and_look_at_its_axis():
    pair, space, _, visited, observation = large_space_case(200)
    params = box_parameters(pair.current, 200)
    assert len(space) == 200 and len(visited) == 2 and len(observation) > 100
    bottom, top = params["axis_z"]
    for view in space:
        aim = np.array([*params["target"][:2], np.clip(view.position[2], bottom, top)])
        assert np.linalg.norm(view.position - aim) > BOX_CLEARANCE
    # the clearance exceeds every current-plant point's distance from the axis
    axis_points = np.column_stack([np.broadcast_to(params["target"][:2], (len(pair.current), 2)),
                                   np.clip(pair.current[:, 2], bottom, top)])
    assert np.linalg.norm(pair.current - axis_points, axis=1).max() < BOX_CLEARANCE - 0.04


def test_row_is_consistent_and_printed(tmp_path, capsys):
    row = large_space_row(150, repeats=1, profile="paper")
    assert row.n_views == 150 and row.repeats == 1 and row.profile == "paper"
    assert row.objective == row.planned_views and row.bound <= row.objective
    assert row.status in ("optimal", "feasible") and (row.status != "optimal" or row.bound == row.objective)
    assert 0.9 < row.measured_coverage <= 1.0 and row.predicted_coverage == 1.0
    assert 0 < row.visibility_seconds <= row.total_seconds and row.visibility_cpu_seconds > 0
    assert f"| 150 | {row.visibility_seconds:.2f} (" in format_row(row)

    out = tmp_path / "row.json"
    assert main(["bench", "large-space", "--views", "120", "--repeats", "1", "--profile", "paper",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "120 box candidates" in printed and json.loads(out.read_text())["n_views"] == 120


def test_shell_case_views_lie_in_the_shell_above_the_centroid():
    from tpvp.bench.large_space import SHELL_RADII

    pair, space, _, visited, observation = large_space_case(200, space="shell")
    centroid = pair.current.mean(axis=0)
    offsets = space.positions - centroid
    distance = np.linalg.norm(offsets, axis=1)
    assert len(space) == 200 and len(visited) == 2 and len(observation) > 100
    assert np.all((distance >= SHELL_RADII[0] - 1e-9) & (distance <= SHELL_RADII[1] + 1e-9))
    assert np.all(offsets[:, 2] >= -1e-9)
    # every view looks at the centroid
    forward = np.array([view.forward for view in space])
    assert np.allclose(forward, -offsets / distance[:, None], atol=1e-6)


def test_shell_row_with_load_is_printed():
    row = large_space_row(120, repeats=1, profile="paper", space="shell", load=1)
    assert row.space == "shell" and row.load == 1 and row.n_views == 120
    assert row.bound <= row.objective == row.planned_views
    assert row.runs == ((row.status, row.objective, row.bound),)
    text = format_row(row)
    assert "120 shell candidates" in text and "1 spinning processes beside" in text and "runs:" not in text
    two = dataclasses.replace(row, repeats=2, runs=(("optimal", 3.0, 3.0), ("feasible", 4.0, 2.0)))
    assert format_row(two).splitlines()[-1] == "runs: optimal 3 (3), feasible 4 (2)"


@pytest.mark.parametrize("kwargs, message", [({"space": "cube"}, "space must be one of"),
                                             ({"load": -1}, "load must be >= 0")])
def test_bad_space_or_load_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        large_space_row(50, repeats=1, **kwargs)


def test_cpu_load_runs_its_processes_only_inside_the_block():
    import multiprocessing

    from tpvp.bench import cpu_load

    with cpu_load(2):
        running = [p for p in multiprocessing.active_children() if p.is_alive()]
        assert len(running) == 2
    assert multiprocessing.active_children() == []
