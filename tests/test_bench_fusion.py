"""``tpvp bench fusion``: its pose-error figures on known poses and one small real run."""

import json

import numpy as np
import pytest

from tpvp.bench.fusion import _common_motion, _moved, _pose_error
from tpvp.cli import main
from tpvp.sim.sensor import rotation_vector_matrix
from tpvp.viewspace import View, hemisphere, matrix_to_quaternion


def _turned(view: View, rotvec, shift) -> View:
    m = np.eye(4)
    m[:3, :3] = rotation_vector_matrix(np.asarray(rotvec, dtype=float))
    m[:3, 3] = shift
    out = m @ view.matrix
    return View(view.id, out[:3, 3], matrix_to_quaternion(out[:3, :3]))


def test_pose_error_is_the_camera_centre_distance_and_rotation_angle():
    view = hemisphere()[3]
    moved = View(view.id, view.position + [0.003, 0.0, 0.004], view.orientation)
    assert _pose_error(moved, view) == pytest.approx((5.0, 0.0), abs=1e-6)
    turned = View(view.id, view.position, matrix_to_quaternion(view.rotation @ rotation_vector_matrix(
        np.radians([0.0, 0.5, 0.0]))))
    assert _pose_error(turned, view) == pytest.approx((0.0, 0.5), abs=1e-6)


def test_a_motion_common_to_all_poses_is_not_an_error():
    views = list(hemisphere())[:8]
    common = [_turned(v, [0.0, 0.0, 0.01], [0.002, -0.001, 0.003]) for v in views]
    motion = _common_motion(common, views)
    for c, v in zip(common, views):
        assert _pose_error(_moved(c, motion), v) == pytest.approx((0.0, 0.0), abs=1e-4)
    # one pose off by 4 mm on top of the common motion stays off by about that much
    common[0] = View(common[0].id, common[0].position + [0.004, 0.0, 0.0], common[0].orientation)
    motion = _common_motion(common, views)
    assert _pose_error(_moved(common[0], motion), views[0])[0] == pytest.approx(3.5, abs=0.5)


def test_the_command_fuses_each_cycle_and_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "fusion.json"
    md = tmp_path / "fusion.md"
    assert main(["bench", "fusion", "--cycles", "1", "--views", "6", "--pose-error", "1,0.25",
                 "--json", str(out), "--markdown", str(md)]) == 0
    report = json.loads(out.read_text())
    (cycle,) = report["cycles"]
    assert cycle["frames"] == 6 and report["setup"]["views"] == 6
    assert cycle["points"] > 500 and cycle["seconds"]["total"] > 0
    assert cycle["to_truth_mm"] < cycle["union_to_truth_mm"]  # one surface, not six displaced copies
    assert 0.5 < cycle["pose_error_before_mm"] < 2.0
    assert report["summary"]["seconds_p50"] == cycle["seconds"]["total"]
    assert "fusion seconds p50" in capsys.readouterr().out and "| frame | seconds |" in md.read_text()


def test_bad_options_are_refused(capsys):
    assert main(["bench", "fusion", "--views", "40"]) == 2
    assert "--views must be in 1..32, got 40" in capsys.readouterr().err
    assert main(["bench", "fusion", "--sensor", "points"]) == 2
    assert "needs depth images" in capsys.readouterr().err
