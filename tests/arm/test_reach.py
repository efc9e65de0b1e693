"""Reachability of a view space (tpvp.arm.reach): every reachable view's configurations take the
camera to the view, the reasons of the others match a naive per-view reference, and the cache."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tpvp.arm import arm_available

_REASON = arm_available()
if _REASON:
    pytest.skip(_REASON, allow_module_level=True)

from tpvp.arm import reach
from tpvp.arm.environment import CollisionChecker, Environment
from tpvp.arm.ik import solve_ik
from tpvp.arm.reach import REASONS, ReachConfig, reachability
from tpvp.arm.robot import Pose, RobotConfig, load_robot, robot_data_dir
from tpvp.viewspace import View, hemisphere, look_at

PLANT_CENTRE = np.array([0.0, 0.0, 0.15])
PLANT_RADIUS = 0.16
FAR_ID, UNDER_ID = "far", "under_table"


def _plant(seed: int = 51, n: int = 400) -> np.ndarray:
    """A seeded stand-in plant: points in a cylinder of radius 8 cm from 2 to 30 cm above the table."""
    rng = np.random.default_rng(seed)
    angle, r = rng.uniform(0.0, 2 * np.pi, n), 0.08 * np.sqrt(rng.uniform(0.0, 1.0, n))
    return np.column_stack([r * np.cos(angle), r * np.sin(angle), rng.uniform(0.02, 0.3, n)])


def _views() -> list[View]:
    views = list(hemisphere(32, center=PLANT_CENTRE))
    far = np.array([2.5, 0.0, 1.8])  # 3.6 m from the arm's base
    views.append(View(FAR_ID, far, look_at(far, PLANT_CENTRE)))
    under = np.array([-0.25, 0.0, -0.2])  # under the table top, looking up at the plant
    views.append(View(UNDER_ID, under, look_at(under, PLANT_CENTRE)))
    return views


@pytest.fixture(scope="module")
def scene():
    robot = load_robot(RobotConfig(preset="ur5_table", base=Pose(position=(-0.5, 0.0, 0.0))))
    environment = Environment(table_z=0.0, obstacles=(_plant(),), margin=0.02)
    checker = CollisionChecker(robot, environment)
    views = _views()
    result = reachability(robot, checker, views, target=PLANT_CENTRE, radius=PLANT_RADIUS, cache=False)
    return robot, checker, views, result


def _roll_targets(view: View, rolls_deg) -> np.ndarray:
    """(R, 4, 4): the view's camera pose turned about its own optical axis by each roll."""
    out = []
    for roll in np.deg2rad(rolls_deg):
        turn = np.eye(4)
        turn[:2, :2] = [[np.cos(roll), -np.sin(roll)], [np.sin(roll), np.cos(roll)]]
        out.append(view.matrix @ turn)
    return np.stack(out)


def _reference(robot, checker, view: View, config: ReachConfig) -> tuple[str | None, np.ndarray]:
    """The view's reason by a loop over its rolls and solutions, one check at a time, and its
    solutions that pass every check. Reasons are REASONS' order: the last step a solution passed."""
    solutions, converged = [], False
    for target in _roll_targets(view, config.rolls_deg):
        found = solve_ik(robot, target[None])
        solutions.extend(found.configurations[0])
        converged |= bool(found.converged_any[0])
    if not solutions:
        return ("joint_limits" if converged else "no_ik"), np.zeros((0, robot.nq))
    q = np.array(solutions)
    selfc = np.array([checker.self_collides(row) for row in q])
    envc = np.array([checker.environment_collides(row) for row in q])
    blocked = np.array([checker.sight_blocked(row[None], PLANT_CENTRE, PLANT_RADIUS)[0] for row in q])
    good = ~selfc & ~envc & ~blocked
    if good.any():
        return None, q[good]
    if (~selfc & ~envc).any():
        return "line_of_sight", q[:0]
    if (~selfc).any():
        return "environment_collision", q[:0]
    return "self_collision", q[:0]


def _axis_angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def test_reachable_configurations_take_the_camera_to_the_view(scene):
    robot, checker, views, result = scene
    by_id = {v.id: v for v in views}
    assert len(result.reachable_ids) >= 10  # enough views to test on
    for vr in result.views:
        if not vr.reachable:
            assert vr.configurations.shape == (0, robot.nq)
            continue
        q = vr.configurations
        view = by_id[vr.view_id]
        assert 1 <= len(q) <= ReachConfig().max_solutions
        for row in q:
            pose = robot.pin_camera_pose(row)
            assert np.linalg.norm(pose[:3, 3] - view.position) < 1e-8, vr.view_id
            # the optical axis is the view's; the roll about it is one of the rolls tried
            assert _axis_angle(pose[:3, 2], view.forward) < 1e-8, vr.view_id
            roll = np.rad2deg(np.arctan2(view.rotation[:, 0] @ pose[:3, 1], view.rotation[:, 0] @ pose[:3, 0]))
            assert min(abs((roll - r + 180) % 360 - 180) for r in ReachConfig().rolls_deg) < 1e-6
        assert robot.limits.contains(q).all()
        assert checker.valid(q).all()
        assert not checker.sight_blocked(q, PLANT_CENTRE, PLANT_RADIUS).any()


def test_every_view_has_the_reason_of_a_naive_reference(scene):
    robot, checker, views, result = scene
    config = ReachConfig()
    assert [vr.view_id for vr in result.views] == [v.id for v in views]
    seen = set()
    for view, vr in zip(views, result.views):
        expected, good = _reference(robot, checker, view, config)
        assert vr.reason == expected, f"view {view.id}: {vr.reason} but the reference says {expected}"
        assert vr.reason is None or vr.reason in REASONS
        seen.add(vr.reason)
        if vr.reachable:  # the kept configurations are among the reference's good ones
            for row in vr.configurations:
                assert np.abs(good - row).max(axis=1).min() < 1e-9
            assert len(vr.configurations) == min(len(good), config.max_solutions)
    # the sample covers reachable views and at least three reasons
    assert None in seen and len(seen - {None}) >= 3, seen


def test_views_behind_a_narrow_shoulder_are_refused_for_joint_limits():
    path = robot_data_dir() / "example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    text, n = re.subn(r'(<joint name="shoulder_pan_joint".*?<limit [^>]*?)lower="[^"]*" upper="[^"]*"',
                      r'\1lower="-0.5" upper="0.5"', path.read_text(), count=1, flags=re.DOTALL)
    assert n == 1
    robot = load_robot(RobotConfig(urdf=text, srdf=str(path.parent.parent / "srdf/ur5.srdf"),
                                   base=Pose(position=(-0.5, 0.0, 0.0)), mount=Pose(position=(0.0, 0.0, 0.05))))
    assert (robot.limits.lower[0], robot.limits.upper[0]) == (-0.5, 0.5)
    checker = CollisionChecker(robot, Environment(table_z=0.0, obstacles=(_plant(),), margin=0.02))
    views = list(hemisphere(32, center=PLANT_CENTRE))
    result = reachability(robot, checker, views, target=PLANT_CENTRE, radius=PLANT_RADIUS, cache=False)
    for view, vr in zip(views, result.views):
        assert vr.reason == _reference(robot, checker, view, ReachConfig())[0], view.id
        assert robot.limits.contains(vr.configurations).all()
    assert result.counts()["joint_limits"] >= 1


def test_a_view_three_metres_away_is_no_ik(scene):
    *_, result = scene
    assert result.unreachable[FAR_ID] == "no_ik"


def test_a_view_under_the_table_is_refused_for_the_collision(scene):
    robot, checker, views, result = scene
    under = next(v for v in views if v.id == UNDER_ID)
    # derived: the arm reaches the pose (solutions within the limits) ...
    solutions = np.vstack([solve_ik(robot, t[None]).configurations[0] for t in _roll_targets(under, (0, 90, 180, 270))])
    assert len(solutions) > 0
    # ... free of itself for some solution, but always in the table
    assert not all(checker.self_collides(row) for row in solutions)
    assert all(checker.environment_collides(row) for row in solutions)
    assert result.unreachable[UNDER_ID] == "environment_collision"


def test_counts_sum_to_the_number_of_views(scene):
    *_, views, result = scene
    counts = result.counts()
    assert set(counts) == {"reachable", *REASONS}
    assert sum(counts.values()) == len(views)
    assert counts["reachable"] == len(result.reachable_ids)
    for reason in REASONS:
        assert counts[reason] == sum(1 for r in result.unreachable.values() if r == reason)
    summary = result.summary()
    assert summary["counts"] == counts and summary["unreachable"] == result.unreachable
    with pytest.raises(KeyError):
        result.configurations("no such view")


def test_the_cache_returns_the_same_result_and_follows_the_environment(scene):
    robot, checker, views, result = scene
    reach._CACHE.clear()  # the module's cache: start from empty, whatever ran before
    first = reachability(robot, checker, views, target=PLANT_CENTRE, radius=PLANT_RADIUS)
    again = reachability(robot, checker, views, target=PLANT_CENTRE, radius=PLANT_RADIUS)
    assert not first.cached and again.cached
    assert again.key == first.key == result.key
    for a, b, c in zip(first.views, again.views, result.views):
        assert a.view_id == b.view_id == c.view_id and a.reason == b.reason == c.reason
        np.testing.assert_array_equal(a.configurations, b.configurations)
        np.testing.assert_array_equal(a.configurations, c.configurations)  # cache=False computes the same
    wider = CollisionChecker(robot, Environment(table_z=0.0, obstacles=(_plant(),), margin=0.03))
    other = reachability(robot, wider, views, target=PLANT_CENTRE, radius=PLANT_RADIUS)
    assert other.key != first.key and not other.cached
    fewer_rolls = reachability(robot, checker, views, target=PLANT_CENTRE, radius=PLANT_RADIUS,
                               config=ReachConfig(rolls_deg=(0.0,)))
    assert fewer_rolls.key != first.key and not fewer_rolls.cached


def test_rail_views_are_reached_along_the_rail():
    robot = load_robot(preset="ur5_rail")
    checker = CollisionChecker(robot, Environment(obstacles=(_plant(),), margin=0.02))  # no table: see test_environment
    views = [View(f"row{k}", p, look_at(p, (x, 0.0, 0.15)))
             for k, (x, p) in enumerate((x, np.array([x, 0.25, 0.35])) for x in (-0.4, 0.0, 0.4))]
    result = reachability(robot, checker, views, target=PLANT_CENTRE, radius=PLANT_RADIUS, cache=False)
    assert result.reachable_ids == ["row0", "row1", "row2"]
    offsets = np.asarray(ReachConfig().rail_offsets)
    for view, vr in zip(views, result.views):
        for row in vr.configurations:
            assert np.linalg.norm(robot.pin_camera_pose(row)[:3, 3] - view.position) < 1e-8
            # the rail stands at one of the offsets around the view's place along it
            assert np.abs(row[0] - np.clip(view.position[0] + offsets, -0.6, 0.6)).min() < 1e-12
        assert robot.limits.contains(vr.configurations).all()
