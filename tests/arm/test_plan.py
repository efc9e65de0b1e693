"""The planning cycle on a UR5: only reachable views, each at its pose, every move collision free.

The checks are independent of the planner: Pinocchio's own forward kinematics for the poses, a
checker built anew for the collisions, and each move re-sampled 4 x finer than the planner did.
"""

import numpy as np
import pytest

from tpvp.arm import arm_available

if arm_available():
    pytest.skip(arm_available(), allow_module_level=True)

from tpvp import viewspace  # noqa: E402
from tpvp.arm.environment import CollisionChecker  # noqa: E402
from tpvp.arm.plan import ArmConfig, plan_on_arm, plant_environment, route_on_arm  # noqa: E402
from tpvp.arm.reach import reachability  # noqa: E402
from tpvp.arm.robot import Pose, RobotConfig, load_robot  # noqa: E402
from tpvp.errors import PlanningError  # noqa: E402


@pytest.fixture(scope="module")
def case():
    from tpvp.bench.large_space import box_parameters
    from tpvp.data.series import bundled_series, series_pairs
    from tpvp.sim.scanner import GroundTruth, Scanner

    tomato = next(s for s in bundled_series() if s.name == "tomato")
    pair = series_pairs(tomato, last=1, kind="tomato")[0]
    space = viewspace.build("box", **box_parameters(pair.current, 200, 0))
    bottom = float(pair.current[:, 2].min())
    robot = load_robot(RobotConfig(preset="ur5_table", base=Pose(position=(-0.5, 0.0, bottom))))
    scanner = Scanner(GroundTruth.from_points(pair.current), table=True)
    return pair, space, robot, scanner


def _first_reachable(robot, pair, space):
    env = plant_environment(pair.prior)
    checker = CollisionChecker(robot, env)
    centre = pair.prior.mean(axis=0)
    reach = reachability(robot, checker, space, target=centre,
                         radius=float(np.linalg.norm(pair.prior - centre, axis=1).max()), cache=False)
    near = np.argsort(np.linalg.norm(space.positions - (centre + [-0.3, 0.0, 0.15]), axis=1))
    return next(space.ids[i] for i in near if space.ids[i] in set(reach.reachable_ids))


@pytest.mark.slow
@pytest.mark.parametrize("order", ["joint", "euclidean"])
def test_plan_on_arm_plans_only_reachable_views_with_collision_free_moves(case, order):
    pair, space, robot, scanner = case
    first = _first_reachable(robot, pair, space)
    observation = scanner.capture(space.get(first)).points
    config = ArmConfig(deterministic=True)
    plan, route, reach = plan_on_arm(pair.prior, observation, space, robot=robot, visited=[first],
                                     config=config, order=order)
    assert set(route.view_ids) == set(plan.view_ids)
    assert set(route.view_ids) <= set(reach.reachable_ids)
    # independent checks: Pinocchio's kinematics, a new checker, moves 4 x finer
    env = plant_environment(np.vstack([pair.prior, observation]), margin=config.margin,
                            resolution=config.obstacle_resolution)
    fresh = CollisionChecker(robot, env)
    for view_id, q in zip(route.view_ids, route.configurations):
        view = space.get(view_id)
        pose = robot.pin_camera_pose(q)
        np.testing.assert_allclose(pose[:3, 3], view.position, atol=1e-8)
        axis = viewspace.quaternion_to_matrix(view.orientation)[:, 2]
        assert pose[:3, 2] @ axis > 1 - 1e-10
        assert fresh.valid(q[None])[0]
    step = config.resolution / 4
    for leg in route.legs:
        for a, b in zip(leg.waypoints, leg.waypoints[1:]):
            n = max(2, int(np.ceil(np.abs(b - a).max() / step)) + 1)
            assert fresh.valid(a + np.linspace(0, 1, n)[:, None] * (b - a)).all()
    # arrival times are the moves' times, summed
    np.testing.assert_allclose(route.arrival, np.cumsum([leg.seconds for leg in route.legs]))
    assert route.total_seconds == pytest.approx(route.arrival[-1])


def test_route_refuses_a_view_the_arm_cannot_reach(case):
    pair, space, robot, _ = case
    checker = CollisionChecker(robot, plant_environment(pair.prior))
    centre = pair.prior.mean(axis=0)
    reach = reachability(robot, checker, space, target=centre, radius=0.12, cache=False)
    unreachable = next(iter(reach.unreachable))
    with pytest.raises(PlanningError, match=f"cannot reach views \\['{unreachable}'\\]"):
        route_on_arm(robot, checker, reach, [reach.reachable_ids[0], unreachable])


def test_a_robot_that_reaches_no_view_is_a_clear_error(case):
    pair, space, _, scanner = case
    far = load_robot(RobotConfig(preset="ur5_table", base=Pose(position=(-5.0, 0.0, 0.0))))
    observation = scanner.capture(space[0]).points
    with pytest.raises(PlanningError, match="reaches no view"):
        plan_on_arm(pair.prior, observation, space, robot=far, visited=[space.ids[0]])
