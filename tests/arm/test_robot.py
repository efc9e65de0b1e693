"""The arm model (tpvp.arm.robot): batched kinematics against Pinocchio's, the base, mount and rail
as composed transforms, joint limits from the URDF, wrap(), and the errors of bad input."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from tpvp.arm import arm_available

_REASON = arm_available()
if _REASON:
    pytest.skip(_REASON, allow_module_level=True)

import pinocchio as pin

from tpvp.arm.robot import Pose, RailConfig, RobotConfig, load_robot, robot_data_dir

PRESETS = ("ur5_table", "ur10_table", "ur5_rail")


def _sample(robot, n: int, seed: int) -> np.ndarray:
    """``n`` configurations uniform within the joint limits (the rail's included)."""
    return np.random.default_rng(seed).uniform(robot.limits.lower, robot.limits.upper, (n, robot.nq))


def _random_pose(rng) -> Pose:
    quat = rng.normal(size=4)
    return Pose(position=tuple(rng.uniform(-1.0, 1.0, 3)), orientation=tuple(quat / np.linalg.norm(quat)))


def _translation(t) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = t
    return out


def _urdf_path(name: str) -> str:
    return str(robot_data_dir() / f"example-robot-data/robots/ur_description/urdf/{name}_robot.urdf")


def _urdf_limits(name: str) -> dict[str, tuple[float, float, float]]:
    """``{joint: (lower, upper, velocity)}`` of the movable joints, read from the URDF's XML."""
    root = ET.parse(_urdf_path(name)).getroot()
    out = {}
    for joint in root.iter("joint"):
        if joint.get("type") in ("revolute", "prismatic"):
            limit = joint.find("limit")
            out[joint.get("name")] = (float(limit.get("lower")), float(limit.get("upper")),
                                      float(limit.get("velocity")))
    return out


# ------------------------------------------------------------------------------------------------
# kinematics


@pytest.mark.parametrize("preset", PRESETS)
def test_batched_camera_poses_equal_pinocchio_frames_forward_kinematics(load_preset, preset):
    robot = load_preset(preset)
    q = _sample(robot, 50, seed=11)
    batched = robot.camera_poses(q)
    reference = np.stack([robot.pin_camera_pose(row) for row in q])
    assert batched.shape == (50, 4, 4)
    np.testing.assert_allclose(batched, reference, rtol=0, atol=1e-12)
    # the leading shape is kept: one configuration gives one (4, 4) pose
    np.testing.assert_allclose(robot.camera_poses(q[0]), reference[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("preset", PRESETS)
def test_batched_jacobian_equals_pinocchio_local_world_aligned(load_preset, preset):
    robot = load_preset(preset)
    q = _sample(robot, 20, seed=12)
    poses, jac = robot._forward(q, jacobian=True)
    assert jac.shape == (20, 6, robot.nq)
    data = robot.model.createData()
    for k, row in enumerate(q):
        reference = pin.computeFrameJacobian(robot.model, data, row, robot.camera_frame, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(jac[k], reference, rtol=0, atol=1e-12)
        np.testing.assert_allclose(poses[k], robot.pin_camera_pose(row), rtol=0, atol=1e-12)


@pytest.mark.parametrize("preset", PRESETS)
def test_batched_jacobian_equals_finite_differences_of_camera_poses(load_preset, preset):
    robot = load_preset(preset)
    q = _sample(robot, 10, seed=13)
    _, jac = robot._forward(q, jacobian=True)
    h = 1e-6
    for k, row in enumerate(q):
        numeric = np.zeros((6, robot.nq))
        for i in range(robot.nq):
            step = np.zeros(robot.nq)
            step[i] = h
            plus, minus = robot.camera_poses(row + step), robot.camera_poses(row - step)
            numeric[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            # world-frame angular velocity: the rotation vector of R(q + h) R(q - h)^T over 2h
            numeric[3:, i] = pin.log3(plus[:3, :3] @ minus[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(jac[k], numeric, rtol=0, atol=1e-7)


# ------------------------------------------------------------------------------------------------
# base pose, mount and rail


def test_base_and_mount_compose_with_tool0_in_the_arm_base():
    rng = np.random.default_rng(21)
    base, mount = _random_pose(rng), _random_pose(rng)
    bare = load_robot(RobotConfig(urdf=_urdf_path("ur5")))  # base and mount the identity
    placed = load_robot(RobotConfig(urdf=_urdf_path("ur5"), base=base, mount=mount))
    tool0 = bare.model.getFrameId("tool0")
    data = bare.model.createData()
    q = _sample(bare, 20, seed=22)
    composed = []
    for row in q:
        pin.framesForwardKinematics(bare.model, data, row)
        composed.append(base.matrix() @ data.oMf[tool0].homogeneous @ mount.matrix())
    composed = np.stack(composed)
    np.testing.assert_allclose(placed.camera_poses(q), composed, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.stack([placed.pin_camera_pose(row) for row in q]), composed, rtol=0, atol=1e-12)
    # without base and mount the camera frame is tool0 itself (data holds the last row's)
    np.testing.assert_allclose(bare.camera_poses(q[-1]), data.oMf[tool0].homogeneous, rtol=0, atol=1e-12)


def test_rail_moves_the_camera_by_s_times_its_unit_axis():
    rng = np.random.default_rng(23)
    base, mount = _random_pose(rng), _random_pose(rng)
    axis = np.array([1.0, 2.0, -0.5])  # not unit: the rail moves along its direction, s metres
    rail = load_robot(RobotConfig(urdf=_urdf_path("ur5"), base=base, mount=mount,
                                  rail=RailConfig(axis=tuple(axis), lower=-0.8, upper=0.8)))
    table = load_robot(RobotConfig(urdf=_urdf_path("ur5"), base=base, mount=mount))
    arm = _sample(table, 20, seed=24)
    s = rng.uniform(-0.8, 0.8, 20)
    moved = rail.camera_poses(np.column_stack([s, arm]))
    still = table.camera_poses(arm)
    shift = np.tile(np.eye(4), (20, 1, 1))
    shift[:, :3, 3] = s[:, None] * axis / np.linalg.norm(axis)
    np.testing.assert_allclose(moved, shift @ still, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rail.camera_poses(np.column_stack([np.zeros(20), arm])), still, rtol=0, atol=1e-12)


def test_rail_preset_camera_moves_along_world_x(load_preset):
    robot = load_preset("ur5_rail")
    q = _sample(robot, 10, seed=25)
    at_zero = q.copy()
    at_zero[:, 0] = 0.0
    moved, still = robot.camera_poses(q), robot.camera_poses(at_zero)
    np.testing.assert_allclose(moved[:, :3, :3], still[:, :3, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(moved[:, :3, 3] - still[:, :3, 3], q[:, :1] * [[1.0, 0.0, 0.0]], rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------------------------
# limits and wrap


@pytest.mark.parametrize("name", ["ur5", "ur10"])
def test_limits_are_the_urdf_position_limits_and_scaled_velocities(name):
    urdf = _urdf_limits(name)
    robot = load_robot(RobotConfig(urdf=_urdf_path(name), velocity_scale=0.3, acceleration=1.5))
    limits = robot.limits
    assert limits.names == tuple(urdf)
    np.testing.assert_allclose(limits.lower, [v[0] for v in urdf.values()], rtol=0, atol=1e-12)
    np.testing.assert_allclose(limits.upper, [v[1] for v in urdf.values()], rtol=0, atol=1e-12)
    np.testing.assert_allclose(limits.velocity, [0.3 * v[2] for v in urdf.values()], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(limits.acceleration, np.full(6, 1.5))


def test_limits_take_one_acceleration_per_joint_and_the_rail_first():
    urdf = _urdf_limits("ur5")
    acc = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    table = load_robot(RobotConfig(urdf=_urdf_path("ur5"), acceleration=acc))
    np.testing.assert_array_equal(table.limits.acceleration, acc)
    rail = load_robot(RobotConfig(urdf=_urdf_path("ur5"), acceleration=acc, velocity_scale=0.25,
                                  rail=RailConfig(lower=-0.7, upper=0.4, velocity=0.3, acceleration=0.9)))
    limits = rail.limits
    assert limits.names == ("rail",) + tuple(urdf)
    assert (limits.lower[0], limits.upper[0]) == (-0.7, 0.4)
    assert limits.velocity[0] == 0.3  # m/s as configured: velocity_scale is for the URDF's joints
    np.testing.assert_allclose(limits.velocity[1:], [0.25 * v[2] for v in urdf.values()], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(limits.acceleration, (0.9,) + acc)
    np.testing.assert_allclose(limits.lower[1:], [v[0] for v in urdf.values()], rtol=0, atol=1e-12)


def test_preset_limits_use_the_default_half_velocity(load_preset):
    urdf = _urdf_limits("ur5")
    robot = load_preset("ur5_table")
    np.testing.assert_allclose(robot.limits.velocity, [0.5 * v[2] for v in urdf.values()], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(robot.limits.acceleration, np.full(6, 2.0))


@pytest.mark.parametrize("preset", ["ur5_table", "ur5_rail"])
def test_wrap_keeps_the_pose_and_lands_in_the_central_turn(load_preset, preset):
    robot = load_preset(preset)
    rng = np.random.default_rng(31)
    q = rng.uniform(-4 * np.pi, 4 * np.pi, (200, robot.nq))
    if robot.config.rail is not None:
        q[:, 0] = rng.uniform(robot.limits.lower[0], robot.limits.upper[0], 200)
    wrapped = robot.wrap(q)
    np.testing.assert_allclose(robot.camera_poses(wrapped), robot.camera_poses(q), rtol=0, atol=1e-12)
    centre = 0.5 * (robot.limits.lower + robot.limits.upper)
    revolute = slice(1, None) if robot.config.rail is not None else slice(None)
    offset = (wrapped - centre)[:, revolute]
    assert (offset >= -np.pi - 1e-12).all() and (offset <= np.pi + 1e-12).all()
    turns = (wrapped - q)[:, revolute] / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), rtol=0, atol=1e-9)  # whole turns only
    assert robot.limits.contains(wrapped).all()
    if robot.config.rail is not None:
        np.testing.assert_array_equal(wrapped[:, 0], q[:, 0])
    # q is not changed in place
    assert not np.shares_memory(wrapped, q)


# ------------------------------------------------------------------------------------------------
# the camera body


def test_camera_body_box_has_the_configured_size_in_the_optical_frame():
    size = (0.10, 0.04, 0.03)
    robot = load_robot(RobotConfig(preset="ur5_table", camera_size=size))
    body = next(g for g in robot.geometry.geometryObjects if g.name == "camera_body")
    np.testing.assert_allclose(np.asarray(body.geometry.halfSide), np.asarray(size) / 2, rtol=0, atol=1e-12)
    camera = robot.model.frames[robot.camera_frame]
    assert body.parentJoint == camera.parentJoint
    expected = camera.placement.homogeneous @ _translation((0.0, 0.0, -size[2] / 2))
    np.testing.assert_allclose(body.placement.homogeneous, expected, rtol=0, atol=1e-12)


def test_camera_body_is_left_out_when_its_size_is_zero():
    robot = load_robot(RobotConfig(preset="ur5_table", camera_size=(0.0, 0.0, 0.0)))
    assert "camera_body" not in [g.name for g in robot.geometry.geometryObjects]


# ------------------------------------------------------------------------------------------------
# bad input: each a ValueError naming it


def test_urdf_text_that_does_not_parse():
    with pytest.raises(ValueError, match="urdf does not parse"):
        load_robot(RobotConfig(urdf="<robot name='broken'><link name="))


def test_urdf_path_that_does_not_exist(tmp_path):
    missing = tmp_path / "nowhere" / "arm.urdf"
    with pytest.raises(ValueError, match=r"urdf file '.*nowhere/arm\.urdf' could not be read: No such file"):
        load_robot(RobotConfig(urdf=str(missing)))


def test_tool_frame_not_in_the_urdf(two_link_urdf):
    with pytest.raises(ValueError, match=r"tool_frame 'flange' is not a frame of the urdf .*'tip'"):
        load_robot(RobotConfig(urdf=two_link_urdf('velocity="1"'), tool_frame="flange"))
    # the same URDF with its own frame loads
    robot = load_robot(RobotConfig(urdf=two_link_urdf('velocity="1"'), tool_frame="tip"))
    assert robot.nq == 1 and robot.limits.names == ("j1",)


def test_mount_quaternion_of_norm_two_is_not_a_rigid_transform():
    with pytest.raises(ValueError, match=r"its norm is 2, so this is not a rigid transform"):
        RobotConfig(preset="ur5_table", mount={"orientation": (0.0, 0.0, 0.0, 2.0)})


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_base_position(bad):
    with pytest.raises(ValueError, match=r"position must be finite numbers"):
        RobotConfig(preset="ur5_table", base={"position": (0.0, bad, 0.0)})


def test_revolute_joint_with_zero_velocity_limit(two_link_urdf):
    with pytest.raises(ValueError, match=r"joint limits missing: joints \['j1'\] have no velocity limit"):
        load_robot(RobotConfig(urdf=two_link_urdf('velocity="0"'), tool_frame="tip"))


def test_revolute_joint_without_velocity_attribute(two_link_urdf):
    # urdfdom itself refuses a <limit> without velocity, so this is a parse error (its reason,
    # "limit has no velocity", goes to stderr and is not in the message)
    with pytest.raises(ValueError, match="urdf does not parse"):
        load_robot(RobotConfig(urdf=two_link_urdf(""), tool_frame="tip"))


def test_acceleration_list_of_the_wrong_length():
    with pytest.raises(ValueError, match=r"acceleration has 3 values for an arm of 6 joints"):
        load_robot(RobotConfig(preset="ur5_table", acceleration=(1.0, 2.0, 3.0)))
    # a rail does not count as an arm joint
    with pytest.raises(ValueError, match=r"acceleration has 7 values for an arm of 6 joints"):
        load_robot(RobotConfig(preset="ur5_rail", acceleration=(1.0,) * 7))


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf")])
def test_acceleration_not_positive_and_finite(bad):
    with pytest.raises(ValueError, match=r"acceleration must be positive and finite"):
        RobotConfig(preset="ur5_table", acceleration=bad)


def test_unknown_preset():
    known = r"\['ur10_table', 'ur5_rail', 'ur5_table'\]"
    with pytest.raises(ValueError, match=rf"unknown robot preset 'ur3'; known: {known}"):
        load_robot(preset="ur3")


@pytest.mark.parametrize("lower, upper", [(0.5, 0.5), (0.6, 0.5)])
def test_rail_lower_not_below_upper(lower, upper):
    with pytest.raises(ValueError, match=rf"rail lower \({lower}\) must be below upper \({upper}\)"):
        RailConfig(lower=lower, upper=upper)


def test_rail_axis_zero():
    with pytest.raises(ValueError, match=r"rail axis must be a non-zero vector"):
        RailConfig(axis=(0.0, 0.0, 0.0))


def test_config_needs_a_preset_or_a_urdf():
    with pytest.raises(ValueError, match="load_robot needs a config or a preset"):
        load_robot()
    with pytest.raises(ValueError, match="robot needs a preset or a urdf"):
        load_robot(RobotConfig())
