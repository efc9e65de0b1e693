"""Collision-free moves and routes of a 2-DOF toy arm whose obstacles live in joint space."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tpvp.arm.moves import check_move, collision_free_route, plan_free_move
from tpvp.arm.route import joint_route
from tpvp.arm.timing import JointLimits, move_time, via_time
from tpvp.errors import MotionPlanningError, PlanningError

LIMITS = JointLimits([-3.0, -3.0], [3.0, 3.0], [1.0, 1.0], [2.0, 2.0], names=("shoulder", "elbow"))
RESOLUTION = 0.02


def disc(radius=1.0, center=(0.0, 0.0)):
    """Valid outside a disc around ``center`` and within the limits."""
    def valid(q):
        q = np.asarray(q)
        return (np.hypot(q[:, 0] - center[0], q[:, 1] - center[1]) > radius) & LIMITS.contains(q)
    return valid


def box(lo, hi, limits=LIMITS):
    """Valid outside the axis-aligned box [lo, hi] and within the limits."""
    lo, hi = np.asarray(lo), np.asarray(hi)

    def valid(q):
        q = np.asarray(q)
        return ~np.all((q >= lo) & (q <= hi), axis=1) & limits.contains(q)
    return valid


def _free_densely(waypoints, valid, resolution=RESOLUTION / 10):
    return all(check_move(a, b, valid, resolution=resolution).free for a, b in itertools.pairwise(waypoints))


def test_check_move_samples_and_first_collision_on_a_known_line():
    seen = []

    def recording(q):
        seen.append(np.array(q))
        return box([-0.5, -0.5], [0.5, 0.5])(q)

    check = check_move([-2.0, 0.0], [2.0, 0.0], recording, resolution=0.1)
    # 4 rad in steps of 0.1: 40 segments, 41 samples; x = -2 + 4 t first enters the box at -0.5
    assert check.samples == 41 and not check.free
    assert check.first_collision == pytest.approx(0.375)
    states = np.concatenate(seen)
    np.testing.assert_allclose(states[0], [-2.0, 0.0])
    assert np.max(np.abs(np.diff(states, axis=0))) <= 0.1 + 1e-12
    free = check_move([-2.0, 1.0], [2.0, 1.3], box([-0.5, -0.5], [0.5, 0.5]), resolution=0.3)
    assert free.free and free.first_collision is None and free.samples == 15  # ceil(4 / 0.3) + 1
    assert check_move([1.0, 1.0], [1.0, 1.0], disc(), resolution=0.1).samples == 1
    assert check_move([0.0, 0.0], [2.0, 0.0], disc(), resolution=0.1).first_collision == 0.0
    with pytest.raises(ValueError, match="valid must return one bool per state"):
        check_move([0.0, 0.0], [1.0, 0.0], lambda q: np.ones(1, dtype=bool), resolution=0.1)
    with pytest.raises(ValueError, match="resolution"):
        check_move([0.0, 0.0], [1.0, 0.0], disc(), resolution=0.0)


def test_a_free_straight_move_stays_straight():
    qa, qb = np.array([-2.0, 1.5]), np.array([2.0, 1.6])
    move = plan_free_move(qa, qb, disc(), LIMITS, resolution=RESOLUTION)
    assert move.planner == "straight"
    np.testing.assert_array_equal(move.waypoints, [qa, qb])
    assert move.seconds == pytest.approx(move_time(qa, qb, LIMITS))


def test_a_blocked_move_is_planned_around_the_obstacle_and_free_when_rechecked_finer():
    valid = disc()
    qa, qb = np.array([-2.0, 0.0]), np.array([2.0, 0.1])
    assert not check_move(qa, qb, valid, resolution=RESOLUTION).free
    move = plan_free_move(qa, qb, valid, LIMITS, resolution=RESOLUTION, seed=3)
    assert move.planner == "ompl" and len(move.waypoints) >= 3
    np.testing.assert_array_equal(move.waypoints[[0, -1]], [qa, qb])
    assert _free_densely(move.waypoints, valid)
    assert np.all(LIMITS.contains(move.waypoints))
    assert move.seconds == pytest.approx(via_time(move.waypoints, LIMITS))
    assert move.seconds > move_time(qa, qb, LIMITS)
    again = plan_free_move(qa, qb, valid, LIMITS, resolution=RESOLUTION, seed=3)
    np.testing.assert_array_equal(again.waypoints, move.waypoints)  # seeded


def test_invalid_end_states_raise_naming_them():
    valid = disc()
    with pytest.raises(MotionPlanningError, match=r"the start configuration \[0.1, 0\]"):
        plan_free_move([0.1, 0.0], [2.0, 0.0], valid, LIMITS, resolution=RESOLUTION)
    with pytest.raises(MotionPlanningError, match=r"the goal configuration \[0, -0.5\].*invalid"):
        plan_free_move([2.0, 0.0], [0.0, -0.5], valid, LIMITS, resolution=RESOLUTION)
    assert issubclass(MotionPlanningError, PlanningError) and MotionPlanningError.code == "planning_failed"


def test_no_free_move_through_a_wall_raises_in_the_time_limit():
    wall = box([-0.1, -10.0], [0.1, 10.0])
    with pytest.raises(MotionPlanningError, match=r"no collision-free move from \[-1, 0\] to \[1, 0\]"):
        plan_free_move([-1.0, 0.0], [1.0, 0.0], wall, LIMITS, resolution=RESOLUTION, time_limit_s=0.2)


def test_the_route_detours_around_an_obstacle_between_two_views():
    valid = disc()
    start = np.array([-2.5, 0.0])
    configs = [np.array([[-2.0, 0.0]]), np.array([[2.0, 0.0]]), np.array([[2.5, 0.4]])]
    route, moves = collision_free_route(configs, LIMITS, valid, start=start, resolution=RESOLUTION,
                                        move_time_limit_s=0.5)
    assert route.order == (0, 1, 2) and len(moves) == 3
    assert [m.planner for m in moves] == ["straight", "ompl", "straight"]
    _check_moves(route, moves, start, valid)
    assert route.total_seconds > joint_route(configs, LIMITS, start=start).total_seconds


def test_the_route_takes_another_configuration_rather_than_a_slow_detour():
    # the wall blocks the straight move into the view's first solution, not into its second
    limits = JointLimits([-3.0, -3.0], [3.0, 3.0], [1.0, 0.2], [2.0, 2.0])
    valid = box([0.45, -3.0], [0.55, 0.1], limits)
    start = np.array([-0.3, 0.0])
    configs = [np.array([[0.0, 0.0]]), np.array([[1.0, 0.0], [1.0, 0.3]])]
    assert joint_route(configs, limits, start=start).choice == (0, 0)  # the obstacle ignored
    route, moves = collision_free_route(configs, limits, valid, start=start, resolution=RESOLUTION,
                                        move_time_limit_s=0.5)
    assert route.choice == (0, 1) and [m.planner for m in moves] == ["straight", "straight"]
    _check_moves(route, moves, start, valid, limits)
    assert route.optimal  # the exact solve saw every leg's true time
    assert route.total_seconds == pytest.approx(move_time(start, configs[0][0], limits)
                                                + move_time(configs[0][0], configs[1][1], limits))


def test_the_route_drops_invalid_configurations_and_keeps_the_callers_indices():
    valid = disc()
    configs = [np.array([[0.0, 0.2], [-2.0, 0.0]]), np.array([[0.3, 0.0], [-2.0, 1.5]]), np.array([[-1.5, 2.0]])]
    route, moves = collision_free_route(configs, LIMITS, valid, resolution=RESOLUTION)
    assert dict(zip(route.order, route.choice)) == {0: 1, 1: 1, 2: 0}
    assert len(moves) == 2 and route.leg_seconds[0] == 0.0  # no start: one move fewer than views
    _check_moves(route, moves, None, valid)
    with pytest.raises(MotionPlanningError, match="every configuration of view 1 is invalid"):
        collision_free_route([configs[0], configs[1][:1]], LIMITS, valid, resolution=RESOLUTION)
    with pytest.raises(MotionPlanningError, match="the start configuration"):
        collision_free_route(configs, LIMITS, valid, start=np.zeros(2), resolution=RESOLUTION)


def test_the_route_raises_when_no_leg_can_be_made_free():
    wall = box([-0.1, -10.0], [0.1, 10.0])
    configs = [np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]])]
    with pytest.raises(MotionPlanningError, match="no route through the 2 views"):
        collision_free_route(configs, LIMITS, wall, start=np.array([-1.0, 1.0]), resolution=RESOLUTION,
                             move_time_limit_s=0.1)


def _check_moves(route, moves, start, valid, limits=LIMITS):
    """The moves chain the route's configurations, are free at a 10x finer resolution and make up
    its times."""
    ends = ([start] if start is not None else []) + list(route.configurations)
    for move, a, b in zip(moves, ends, ends[1:]):
        np.testing.assert_array_equal(move.waypoints[[0, -1]], [a, b])
        assert _free_densely(move.waypoints, valid)
        assert move.seconds == pytest.approx(via_time(move.waypoints, limits), rel=1e-12)
    assert route.total_seconds == pytest.approx(sum(m.seconds for m in moves), rel=1e-12)
    legs = ([] if start is not None else [0.0]) + [m.seconds for m in moves]
    np.testing.assert_allclose(route.leg_seconds, legs, rtol=1e-12)
    np.testing.assert_allclose(route.arrival, np.cumsum(legs), rtol=1e-12)
