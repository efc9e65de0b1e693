"""Pose helpers against scipy's Rotation (the oracle) and the library's look_at."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpvp_client import poses
from tpvp.viewspace import hemisphere, look_at

RNG_SEED = 1234


def test_quaternion_to_matrix_matches_scipy():
    rng = np.random.default_rng(RNG_SEED)
    for q in rng.normal(size=(200, 4)):
        q /= np.linalg.norm(q)
        expected = Rotation.from_quat(q).as_matrix()  # scipy: x, y, z, w
        np.testing.assert_allclose(poses.quaternion_to_matrix(q), expected, atol=1e-12)


def test_matrix_to_quaternion_round_trip_and_sign():
    rotations = Rotation.random(500, random_state=RNG_SEED)
    # include the branches of Shepperd's method: near-180-degree turns about each axis
    extra = Rotation.from_rotvec(np.pi * np.eye(3) * 0.999999)
    for r in list(rotations) + list(extra):
        q = poses.matrix_to_quaternion(r.as_matrix())
        assert q[3] >= 0
        expected = r.as_quat()
        expected = expected if expected[3] >= 0 else -expected
        np.testing.assert_allclose(q, expected, atol=1e-9)


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(50):
        q = Rotation.random(random_state=rng.integers(1 << 30)).as_quat()
        q = q if q[3] >= 0 else -q
        pose = (*rng.uniform(-1, 1, 3), *q)
        t = poses.pose_to_matrix(pose)
        np.testing.assert_allclose(t[:3, 3], pose[:3])
        np.testing.assert_allclose(poses.matrix_to_pose(t), pose, atol=1e-12)


def test_look_at_agrees_with_library_and_points_the_axis():
    for view in hemisphere(32):
        pose = poses.look_at_pose(view.position, (0.0, 0.0, 0.0))
        np.testing.assert_allclose(pose[3:], look_at(view.position, (0, 0, 0)), atol=1e-9)
        r = poses.quaternion_to_matrix(pose[3:])
        axis = -np.asarray(view.position) / np.linalg.norm(view.position)
        np.testing.assert_allclose(r[:, 2], axis, atol=1e-9)
    top = poses.look_at_pose((0, 0, 0.4))
    np.testing.assert_allclose(top[3:], look_at((0, 0, 0.4), (0, 0, 0)), atol=1e-9)


def test_view_pose_of_library_view():
    view = hemisphere(32)[5]
    pose = poses.view_pose(view)
    np.testing.assert_allclose(poses.pose_to_matrix(pose), view.matrix, atol=1e-12)


@pytest.mark.parametrize("bad", [(0, 0, 0, 0), (1, 0, 0), (np.nan, 0, 0, 1)])
def test_bad_quaternion_raises(bad):
    with pytest.raises(ValueError, match="quaternion"):
        poses.quaternion_to_matrix(bad)


@pytest.mark.parametrize("bad, norm", [((0, 0, 0, 2), "2"), ((0, 0, 0.5, 0.5), "0.707107"), ((0, 0, 0, 1.0011), "1.0011")])
def test_a_quaternion_that_is_not_unit_is_refused_with_its_norm(bad, norm):
    with pytest.raises(ValueError, match=f"its norm is {norm} "):
        poses.quaternion_to_matrix(bad)


def test_float_noise_in_a_quaternion_is_normalised_as_the_service_does():
    from tpvp.viewspace import QUATERNION_TOLERANCE, unit_quaternion

    assert poses.QUATERNION_TOLERANCE == QUATERNION_TOLERANCE
    q = np.array([0.0, 0.0, 0.0, 1.0009])
    np.testing.assert_allclose(poses.quaternion_to_matrix(q), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(unit_quaternion(q, "q"), [0, 0, 0, 1])


def test_non_rigid_matrix_raises():
    m = np.eye(4)
    m[0, 0] = 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        poses.matrix_to_pose(m)
    m = np.eye(4)
    m[3, 0] = 1.0
    with pytest.raises(ValueError, match="rigid"):
        poses.matrix_to_pose(m)
