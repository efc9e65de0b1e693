"""Inverse kinematics (tpvp.arm.ik): the UR closed form and the numeric solver recover seeded
configurations from their own camera poses (Pinocchio's forward kinematics as the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from tpvp.arm import arm_available

_REASON = arm_available()
if _REASON:
    pytest.skip(_REASON, allow_module_level=True)

import pinocchio as pin

from tpvp.arm import ik
from tpvp.arm.ik import IKConfig, solve_ik, ur_chain
from tpvp.arm.robot import RobotConfig, load_robot

#: Solutions of the closed form reproduce the target pose within these (m, rad).
POSITION_TOL = 1e-8
ROTATION_TOL = 1e-8
#: "The original is among the solutions": every joint within this of it, modulo 2 pi.
SAME_RAD = 1e-6


def _sample(robot, n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(robot.limits.lower, robot.limits.upper, (n, robot.nq))


def _pin_poses(robot, q: np.ndarray) -> np.ndarray:
    return np.stack([robot.pin_camera_pose(row) for row in np.atleast_2d(q)])


def _pose_errors(robot, q: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation (rad) errors of the camera at each row of ``q`` to ``target (4, 4)``,
    by Pinocchio's kinematics and its log3."""
    poses = _pin_poses(robot, q)
    position = np.linalg.norm(poses[:, :3, 3] - target[:3, 3], axis=1)
    rotation = np.array([np.linalg.norm(pin.log3(p[:3, :3] @ target[:3, :3].T)) for p in poses])
    return position, rotation


def _turn_distance(a: np.ndarray, b: np.ndarray, revolute: np.ndarray) -> np.ndarray:
    """Max-norm joint distance between rows of ``a (k, nq)`` and ``b (nq,)``, revolute joints modulo 2 pi."""
    d = a - b
    d[:, revolute] = np.angle(np.exp(1j * d[:, revolute]))
    return np.abs(d).max(axis=1)


@pytest.mark.parametrize("preset", ["ur5_table", "ur10_table", "ur5_rail"])
def test_closed_form_recovers_seeded_configurations(load_preset, preset):
    robot = load_preset(preset)
    assert ur_chain(robot) is not None  # the UR presets use the closed form
    q = _sample(robot, 500, seed=101)
    has_rail = robot.config.rail is not None
    rail = q[:, 0] if has_rail else None
    targets = _pin_poses(robot, q)
    solutions = solve_ik(robot, targets, rail=rail)
    assert len(solutions.configurations) == 500
    assert solutions.converged_any.all()
    revolute = np.arange(robot.nq) >= (1 if has_rail else 0)
    recovered = 0
    for k, found in enumerate(solutions.configurations):
        assert 1 <= len(found) <= 8, f"target {k}: {len(found)} solutions"
        assert robot.limits.contains(found).all()
        if has_rail:
            np.testing.assert_array_equal(found[:, 0], rail[k])  # the rail stays where it was given
        position, rotation = _pose_errors(robot, found, targets[k])
        assert position.max() < POSITION_TOL, f"target {k}: position error {position.max():.3g} m"
        assert rotation.max() < ROTATION_TOL, f"target {k}: rotation error {rotation.max():.3g} rad"
        recovered += bool(_turn_distance(found, q[k], revolute).min() < SAME_RAD)
    # the few lost are near a singularity, where two branches merge within distinct_rad
    assert recovered >= 495, f"only {recovered} of 500 originals among the solutions"


@pytest.mark.parametrize("q, branches", [
    ([0.4, -2.0, 1.5, -0.5, 1.2, 0.3], 8),  # all eight branches in reach
    ([0.4, -1.5, 1.0, -1.0, 1.0, 0.3], 6),
    ([0.4, -1.1, 1.2, -1.7, 1.0, 0.3], 4),  # the flipped wrists put the elbow out of reach
])
def test_closed_form_branches_are_the_numeric_solutions_from_many_seeds(q, branches):
    robot = load_robot(preset="ur5_table")  # its own copy: the closed form is switched off on it
    target = _pin_poses(robot, np.array(q))
    closed = solve_ik(robot, target).configurations[0]
    robot.__dict__["_ur_chain"] = None  # ur_chain's cache: the numeric solver from here on
    numeric = solve_ik(robot, target, config=IKConfig(seeds=256, iterations=100)).configurations[0]
    assert len(closed) == branches
    revolute = np.ones(6, dtype=bool)
    assert _turn_distance(closed, np.array(q), revolute).min() < SAME_RAD
    gaps = [np.abs(closed[i] - closed[j]).max() for i in range(len(closed)) for j in range(i)]
    assert min(gaps) > IKConfig().distinct_rad
    # the same set both ways, modulo whole turns
    for row in numeric:
        assert _turn_distance(closed, row, revolute).min() < 1e-3, f"numeric {row} is no closed-form branch"
    for row in closed:
        assert _turn_distance(numeric, row, revolute).min() < 1e-3, f"closed-form {row} not found numerically"


def test_numeric_solver_on_a_non_ur_arm(six_r_urdf):
    robot = load_robot(RobotConfig(urdf=six_r_urdf, tool_frame="flange"))
    assert robot.nq == 6 and ur_chain(robot) is None  # no base/tool0 frames: the numeric solver
    config = IKConfig()
    q = _sample(robot, 150, seed=102)
    targets = _pin_poses(robot, q)
    solutions = solve_ik(robot, targets, config=config)
    found_any = 0
    for k, found in enumerate(solutions.configurations):
        if len(found) == 0:
            continue
        found_any += 1
        assert robot.limits.contains(found).all()
        position, rotation = _pose_errors(robot, found, targets[k])
        assert position.max() < config.position_tolerance
        assert rotation.max() < config.rotation_tolerance
    assert found_any >= 0.95 * 150, f"found {found_any} of 150"
    assert solutions.converged_any.sum() >= found_any


@pytest.mark.parametrize("preset", ["ur5_table", "ur5_rail"])
def test_numeric_solver_on_a_ur_agrees_with_the_closed_form(load_preset, monkeypatch, preset):
    robot = load_preset(preset)
    q = _sample(robot, 120, seed=103)
    rail = q[:, 0] if robot.config.rail is not None else None
    targets = _pin_poses(robot, q)
    closed = solve_ik(robot, targets, rail=rail)
    monkeypatch.setattr(ik, "ur_chain", lambda _robot: None)  # solve_ik's lookup: the numeric solver
    numeric = solve_ik(robot, targets, rail=rail)
    config = IKConfig()
    found_any, matched, total = 0, 0, 0
    revolute = np.arange(robot.nq) >= (0 if rail is None else 1)
    # near a shoulder or wrist singularity the numeric tolerances (1e-5 m, 1e-4 rad) leave a
    # solution up to ~0.015 rad from the exact branch on this sample; a wrong branch is > 0.1 away
    for k, found in enumerate(numeric.configurations):
        found_any += len(found) > 0
        if len(found):
            if rail is not None:
                np.testing.assert_array_equal(found[:, 0], rail[k])  # the rail is held, not solved for
            position, rotation = _pose_errors(robot, found, targets[k])
            assert position.max() < config.position_tolerance
            assert rotation.max() < config.rotation_tolerance
        for row in found:  # each numeric solution is one of the closed form's branches
            total += 1
            matched += bool(_turn_distance(closed.configurations[k], row, revolute).min() < 0.05)
    assert found_any >= 0.95 * 120, f"found {found_any} of 120"
    assert matched == total, f"{total - matched} of {total} numeric solutions are no closed-form branch"


@pytest.mark.parametrize("solver", ["closed_form", "numeric"])
def test_target_three_metres_away_has_no_solution(load_preset, monkeypatch, six_r_urdf, solver):
    if solver == "closed_form":
        robot = load_preset("ur5_table")
    else:
        robot = load_robot(RobotConfig(urdf=six_r_urdf, tool_frame="flange"))
    target = _pin_poses(robot, np.zeros(robot.nq))
    target[0, :3, 3] = np.asarray(robot.config.base.position) + [3.0, 0.0, 0.5]
    solutions = solve_ik(robot, np.concatenate([target, _pin_poses(robot, _sample(robot, 1, seed=104))]))
    assert len(solutions.configurations[0]) == 0
    assert not solutions.converged_any[0]
    # the reachable target beside it is solved in the same call
    assert len(solutions.configurations[1]) >= 1 and solutions.converged_any[1]


def test_rail_defaults_to_zero_when_not_given(load_preset):
    robot = load_preset("ur5_rail")
    q = _sample(robot, 20, seed=105)
    q[:, 0] = 0.0
    solutions = solve_ik(robot, _pin_poses(robot, q))
    for k, found in enumerate(solutions.configurations):
        assert len(found) >= 1
        np.testing.assert_array_equal(found[:, 0], 0.0)
        position, _ = _pose_errors(robot, found, _pin_poses(robot, q[k])[0])
        assert position.max() < POSITION_TOL


def test_targets_of_the_wrong_shape(load_preset):
    with pytest.raises(ValueError, match=r"targets must have shape \(T, 4, 4\), got \(4, 4\)"):
        solve_ik(load_preset("ur5_table"), np.eye(4))
