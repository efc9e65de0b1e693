"""The simulated world: what the robot reports and what the true camera saw (tpvp.sim.world)."""

from __future__ import annotations

import numpy as np
import pytest

from tpvp.data.series import bundled_series, normalising_similarity
from tpvp.neighbours import Neighbours
from tpvp.sim.sensor import PoseError
from tpvp.sim.world import Sensing, World
from tpvp.viewspace import hemisphere


@pytest.fixture(scope="module")
def plant():
    frame = next(s for s in bundled_series() if s.name == "tomato").frames[-1]
    points = frame.load()
    return normalising_similarity(points).apply(points)


def test_points_sensor_reports_the_seen_voxel_centres(plant):
    world = World(plant, Sensing(sensor="points"), table=True)
    view = hemisphere().get("8")
    capture = world.capture(view)
    assert capture.frame is None
    np.testing.assert_array_equal(capture.voxel_ids, world.scanner.seen_voxels(view))
    np.testing.assert_array_equal(capture.points, world.ground_truth.centers[capture.voxel_ids])


def test_a_pose_error_moves_the_reported_points_with_the_believed_camera(plant):
    sensing = Sensing(sensor="points", pose_error=PoseError(0.003, 1.0))
    world = World(plant, sensing, poses=sensing.pose_model(0))
    view = hemisphere().get("8")
    capture = world.capture(view)
    exact = world.ground_truth.centers[capture.voxel_ids]
    moved = np.linalg.norm(capture.points - exact, axis=1)
    assert moved.mean() > 0.0005  # displaced by millimetres ...
    # ... as a rigid motion: pairwise distances are kept
    i, j = np.arange(0, len(exact), 7), np.arange(3, len(exact), 7)[: len(np.arange(0, len(exact), 7))]
    i = i[: len(j)]
    np.testing.assert_allclose(np.linalg.norm(capture.points[i] - capture.points[j], axis=1),
                               np.linalg.norm(exact[i] - exact[j], axis=1), atol=1e-12)


def test_ideal_images_see_the_plant_from_the_true_pose(plant):
    world = World(plant, Sensing(sensor="ideal"), table=True)
    view = hemisphere().get("17")
    capture = world.capture(view)
    assert capture.frame is not None and capture.frame.view_id == "17"
    np.testing.assert_allclose(capture.frame.pose.position, view.position)
    gap, _ = Neighbours(plant).query(capture.points)
    # the bundled plant is a down-sampled cloud: its splats close the gaps between its points
    spacing = float(np.median(Neighbours(plant).query(plant, k=9)[0][:, 8]))
    assert np.median(gap) < spacing and gap.max() < 3 * spacing
    np.testing.assert_array_equal(capture.voxel_ids, world.scanner.seen_voxels(view))


def test_realistic_images_carry_the_believed_pose_and_the_hand_eye_offset_is_fixed(plant):
    sensing = Sensing(sensor="realistic", hand_eye_error=PoseError(0.002, 0.5))
    view = hemisphere().get("8")
    first = World(plant, sensing, poses=sensing.pose_model(4)).capture(view)
    later = World(plant, sensing, poses=sensing.pose_model(4), seed=9).capture(view)
    offset = np.linalg.norm(first.frame.pose.position - view.position)
    assert offset == pytest.approx(0.002, rel=1e-9)
    np.testing.assert_allclose(later.frame.pose.position, first.frame.pose.position)  # one season, one offset
    assert not np.array_equal(first.frame.depth, later.frame.depth)  # fresh noise each cycle


@pytest.mark.parametrize("kwargs, message", [
    ({"sensor": "sonar"}, "sensor must be one of"),
    ({"sensor": "realistic", "camera": "azure_kinect_nfov"}, "no realistic sensor model"),
    ({"sensor": "realistic", "noise_std": 0.001}, "models its camera's own stereo noise"),
    ({"camera": "fisheye"}, "camera preset must be one of"),
    ({"dropout": 1.0}, "dropout"),
])
def test_bad_sensing_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Sensing(**kwargs)
