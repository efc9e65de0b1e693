"""``tpvp bench arm``: planning for a real arm model: reachable views, joint-space routes, timed scans.

Protocol. Each case is a plant (or a row) on a table with a UR arm of example-robot-data beside it
(``tpvp.arm`` presets, base moved onto the table top at the plant's lowest point):

- ``tomato_ur5``: the bundled tomato pair (prior 03-08, current 03-10, normalised to 0.12 m) and
  the 1000 Poisson-disk box candidates of ``tpvp bench large-space`` (0.8 x 0.8 x 0.5 m around
  the plant, looking at its axis), a UR5 0.5 m from the plant's axis along -x;
- ``tomato_ur10``: the same with a UR10 0.75 m away;
- ``row3_ur5_rail``: the bundled pair in a row of 3 (``tpvp bench rows``'s row and 1000
  candidates), a UR5 on a 1.2 m rail along the row, 0.45 m to its initial-view side.

The arm keeps 2 cm from the plant (prior and this cycle's scans), from a pot (a cylinder of
radius 0.05 m and height 0.03 m under each plant) and stays above the table. The reachable
subset (:func:`tpvp.arm.reach.reachability`) is planned: the visited views are the reachable
candidates nearest to the preferred initial views (single plant: (-0.3, 0, 0.15) m and
(-0.2, +-0.25, 0.25) m from the plant's base; row: the row benchmark's initial views and its
next-best view where reachable), the observation their noise-free scans, the plan
:func:`tpvp.cycle.plan_cycle` (row: :func:`tpvp.rows.plan_row`) with every unreachable view
forbidden. Methods, from the last visited view's first configuration:

- ``tpvp_euclidean``: the plan's views in the camera positions' shortest Euclidean path, then
  timed in joint space: each view's IK solution the quickest to reach from the one before (as a
  controller that solves each pose seeded by its current joints picks it), every move checked and
  planned around where it collides;
- ``tpvp_euclidean_best``: the same order with the IK solutions chosen for the least time over
  the whole order (dynamic programming): the best the Euclidean order can be timed at;
- ``tpvp_joint``: the same views, order and IK solutions chosen together for the least time;
- ``oracle``: the set cover on the current true plant over the reachable candidates at the
  planner's coverage target, routed as ``tpvp_joint``.

Coverage is of the true plant's voxels that some reachable candidate sees. ``unreachable_planned``
counts planned views that an independent check finds unreachable (Pinocchio's own forward
kinematics off the view's pose, outside the limits, a collision in a freshly built checker);
``colliding_moves`` counts moves of the route that a dense re-check (4 x finer) finds colliding.
``plan_seconds`` of ``tpvp_joint`` (``plan_seconds_cold``) is the p50 of ``--repeats`` plans
(reachability + plan + route) each with an empty reachability cache, the first in a fresh
process; ``plan_seconds_cached`` the p50 of ``--repeats`` further plans with it filled. The other
methods' ``plan_seconds`` are the first plan's reachability and planning (oracle: its set cover)
plus their own route.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

METHODS = ("tpvp_euclidean", "tpvp_euclidean_best", "tpvp_joint", "oracle")
CASES = ("tomato_ur5", "tomato_ur10", "row3_ur5_rail")
#: Preferred initial views from the plant's base (single plants), metres.
SINGLE_INITIAL = (np.array([-0.3, 0.0, 0.15]), np.array([-0.2, 0.25, 0.25]), np.array([-0.2, -0.25, 0.25]))
POT_RADIUS, POT_HEIGHT = 0.05, 0.03


def _case(name: str, n_views: int, seed: int):
    """``dict(robot, plants: list[(prior, current, base (3,))], space, initial, row)``."""
    from tpvp import viewspace
    from tpvp.arm.robot import Pose, RailConfig, RobotConfig, load_robot
    from tpvp.bench.large_space import box_parameters
    from tpvp.data.series import bundled_series, series_pairs

    tomato = next(s for s in bundled_series() if s.name == "tomato")
    pair = series_pairs(tomato, last=1, kind="tomato")[0]
    if name.startswith("tomato"):
        space = viewspace.build("box", **box_parameters(pair.current, n_views, seed))
        bottom = float(pair.current[:, 2].min())
        centre = pair.current.mean(axis=0)
        base_xy = -0.5 if name == "tomato_ur5" else -0.75
        preset = "ur5_table" if name == "tomato_ur5" else "ur10_table"
        robot = load_robot(RobotConfig(preset=preset, base=Pose(position=(centre[0] + base_xy, centre[1], bottom))))
        foot = np.array([centre[0], centre[1], bottom])
        return dict(robot=robot, plants=[(pair.prior, pair.current, foot)], space=space,
                    initial=[foot + o for o in SINGLE_INITIAL], row=None)
    from tpvp.bench.rows import row_case

    plants, truths, space, _, initial, _ = row_case([pair], 3, n_views=n_views, seed=seed)
    middle = np.mean([p.position for p in plants], axis=0)
    robot = load_robot(RobotConfig(
        preset="ur5_rail", base=Pose(position=(middle[0], middle[1] - 0.45, 0.0),
                                     orientation=(0.0, 0.0, 0.7071067811865476, 0.7071067811865476)),
        rail=RailConfig(axis=(1.0, 0.0, 0.0), lower=-0.6, upper=0.6)))
    return dict(robot=robot, plants=[(p.prior, t, p.position) for p, t in zip(plants, truths)], space=space,
                initial=[space.get(i).position for i in initial], row=plants)


def run_case(name: str, *, n_views: int = 1000, seed: int = 0, repeats: int = 3, deterministic: bool = False,
             planner_profile: str = "fine") -> dict:
    """One case through every method (see the module): its record."""
    from tpvp.arm import reach as reach_module
    from tpvp.arm.environment import CollisionChecker, Environment, Pot
    from tpvp.arm.plan import ArmConfig, bounding_sphere, route_on_arm
    from tpvp.arm.reach import reachability
    from tpvp.cycle import get_profile
    from tpvp.metrics import surface_coverage
    from tpvp.sim.scanner import GroundTruth, Scanner

    case = _case(name, n_views, seed)
    robot, space = case["robot"], case["space"]
    truth = np.vstack([c for _, c, _ in case["plants"]])
    prior = np.vstack([p for p, _, _ in case["plants"]])
    scanner = Scanner(GroundTruth.from_points(truth), table=case["row"] is None)
    config = ArmConfig(deterministic=deterministic)
    planner = get_profile(planner_profile)
    if case["row"] is None:
        planner = planner.model_copy(update={"visibility": planner.visibility.model_copy(update={"table": True})})
    pots = tuple(Pot((float(f[0]), float(f[1])), float(f[2]), POT_HEIGHT, POT_RADIUS) for _, _, f in case["plants"])
    table_z = float(min(f[2] for _, _, f in case["plants"]))

    def environment(observation: np.ndarray) -> Environment:
        return Environment(table_z=table_z, table_center=(float(truth[:, 0].mean()), float(truth[:, 1].mean())),
                           pot=pots[0] if len(pots) == 1 else None,
                           obstacles=(np.vstack([prior, observation]),), margin=config.margin,
                           obstacle_resolution=config.obstacle_resolution)

    centre, radius = bounding_sphere(prior)
    # the visited views: reachable candidates nearest the preferred initial views, reached with
    # the environment of the prior alone (the scans come from them)
    first_env = environment(np.zeros((0, 3)))
    first_reach = reachability(robot, CollisionChecker(robot, first_env), space, target=centre, radius=radius,
                               config=config.reach, cache=False)
    reachable = np.array([v.reachable for v in first_reach.views])
    if not reachable.any():
        raise RuntimeError(f"{name}: the arm reaches no candidate")
    visited: list[str] = []
    for target in case["initial"]:
        d = np.where(reachable, np.linalg.norm(space.positions - target, axis=1), np.inf)
        best = space.ids[int(np.argmin(d))]
        if best not in visited:
            visited.append(best)
    observation = np.vstack([scanner.capture(space.get(i)).points for i in visited])

    def plan_once(clear_cache: bool):
        if clear_cache:
            reach_module._CACHE.clear()
        t0 = time.perf_counter()
        checker = CollisionChecker(robot, environment(observation))
        reach = reachability(robot, checker, space, target=centre, radius=radius, config=config.reach)
        t1 = time.perf_counter()
        # only the reachable candidates are planned over (the visibility of the others is not computed)
        reachable_space = space.subset([i for i in space.ids if i in set(reach.reachable_ids) | set(visited)])
        view_ids = _plan_views(case, prior, observation, reachable_space, visited, (), planner)
        t2 = time.perf_counter()
        start = reach.configurations(visited[-1])[0]
        route = route_on_arm(robot, checker, reach, view_ids, start=start, config=config, order="joint")
        t3 = time.perf_counter()
        return dict(reach=reach, checker=checker, view_ids=view_ids, start=start, route=route,
                    seconds=dict(reach=t1 - t0, plan=t2 - t1, route=t3 - t2, total=t3 - t0))

    colds = [plan_once(True) for _ in range(max(1, repeats))]
    cold = colds[0]
    cold_p50 = float(statistics.median(c["seconds"]["total"] for c in colds))
    warm = [plan_once(False)["seconds"]["total"] for _ in range(repeats)]
    reach, checker, start = cold["reach"], cold["checker"], cold["start"]
    seen = scanner.visibility(space)
    reach_rows = np.flatnonzero([v.reachable for v in reach.views])
    seen_reachable = seen[reach_rows]
    row_of = {space.ids[r]: k for k, r in enumerate(reach_rows)}

    def coverage(ids) -> float:
        rows = [row_of[i] for i in ids if i in row_of]
        captured = seen_reachable[rows].indices if rows else np.zeros(0, dtype=np.int64)
        return 100.0 * surface_coverage(captured, seen_reachable)

    best = config.model_copy(update={"euclidean_branches": "best"})
    routes = {
        "tpvp_euclidean": route_on_arm(robot, checker, reach, cold["view_ids"], start=start, config=config,
                                       order="euclidean"),
        "tpvp_euclidean_best": route_on_arm(robot, checker, reach, cold["view_ids"], start=start, config=best,
                                            order="euclidean"),
        "tpvp_joint": cold["route"],
    }
    t = time.perf_counter()
    oracle_ids = _oracle_views(seen_reachable, reach_rows, space, visited, planner)
    oracle_seconds = time.perf_counter() - t
    routes["oracle"] = route_on_arm(robot, checker, reach, oracle_ids, start=start, config=config, order="joint")
    independent = CollisionChecker(robot, environment(observation))
    methods = {}
    for method, route in routes.items():
        plan_seconds = cold_p50 if method == "tpvp_joint" else (
            cold["seconds"]["reach"] + cold["seconds"]["plan"] + route.seconds if method.startswith("tpvp_euclidean")
            else cold["seconds"]["reach"] + oracle_seconds + route.seconds)
        methods[method] = {
            "views": len(route.view_ids), "coverage": coverage(visited + list(route.view_ids)),
            "route_seconds": route.total_seconds, "path_length": route.path_length,
            "plan_seconds": plan_seconds, "route_solve_seconds": route.seconds,
            "reachable": len(reach_rows), "unreachable_planned": _unreachable_planned(robot, independent, space, route),
            "colliding_moves": _colliding_moves(independent, route, config.resolution / 4),
            "detours": sum(leg.planner != "straight" for leg in route.legs),
        }
    return {
        "case": name, "robot": robot.config.urdf.rsplit("/", 1)[-1], "candidates": len(space),
        "reachable": len(reach_rows), "reach_counts": reach.counts(), "visited": visited,
        "ik_seconds": reach.ik_seconds, "check_seconds": reach.check_seconds,
        "collision_checks": reach.collision_checks, "stage_seconds": cold["seconds"],
        "plan_seconds_cold": cold_p50, "plan_seconds_cold_runs": [c["seconds"]["total"] for c in colds],
        "plan_seconds_cached": float(statistics.median(warm)) if warm else None,
        "methods": methods,
        "joint_vs_euclidean": 1.0 - methods["tpvp_joint"]["route_seconds"] / methods["tpvp_euclidean"]["route_seconds"],
        "joint_vs_euclidean_best": 1.0 - methods["tpvp_joint"]["route_seconds"]
        / methods["tpvp_euclidean_best"]["route_seconds"],
    }


def _plan_views(case, prior, observation, space, visited, forbidden, planner) -> tuple[str, ...]:
    if case["row"] is None:
        from tpvp.cycle import plan_cycle

        return plan_cycle(prior, observation, space, visited=visited, forbidden=forbidden, config=planner).view_ids
    from tpvp.rows import RowConfig, plan_row

    plan = plan_row(case["row"], observation, space, visited=visited, forbidden=forbidden,
                    config=RowConfig(planner=planner))
    return tuple(plan.view_ids)


def _oracle_views(seen_reachable, reach_rows, space, visited, planner) -> list[str]:
    from tpvp.setcover import solve_set_cover

    local = {space.ids[r]: k for k, r in enumerate(reach_rows)}
    cover = solve_set_cover(seen_reachable, visited=[local[i] for i in visited if i in local],
                            target_coverage=planner.setcover.target_coverage,
                            time_limit_s=planner.setcover.time_limit_s, num_workers=planner.setcover.num_workers)
    return [space.ids[reach_rows[k]] for k in cover.views]


def _unreachable_planned(robot, checker, space, route) -> int:
    """Planned views whose configuration does not put the camera on the view (Pinocchio's own
    kinematics: position within 1 um, optical axis within 1e-6 rad), is outside the limits or
    collides in ``checker`` (built apart from the planner's)."""
    from tpvp.viewspace import quaternion_to_matrix

    bad = 0
    for view_id, q in zip(route.view_ids, route.configurations):
        view = space.get(view_id)
        pose = robot.pin_camera_pose(q)
        axis = quaternion_to_matrix(view.orientation)[:, 2]
        off = np.linalg.norm(pose[:3, 3] - view.position) > 1e-6 or np.arccos(
            np.clip(pose[:3, 2] @ axis, -1, 1)) > 1e-6
        if off or not robot.limits.contains(q[None])[0] or not checker.valid(q[None])[0]:
            bad += 1
    return bad


def _colliding_moves(checker, route, resolution: float) -> int:
    """Moves of ``route`` that collide somewhere, each segment sampled every ``resolution`` rad."""
    bad = 0
    for leg in route.legs:
        pts = leg.waypoints
        for a, b in zip(pts, pts[1:]):
            n = max(2, int(np.ceil(np.abs(b - a).max() / resolution)) + 1)
            q = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
            if not checker.valid(q).all():
                bad += 1
                break
    return bad


def summarise(cases: list[dict]) -> dict:
    """``summary[case][method]`` of the figures, and per case the joint route's saving."""
    return {c["case"]: {**{m: dict(c["methods"][m]) for m in METHODS},
                        "joint_vs_euclidean": c["joint_vs_euclidean"],
                        "joint_vs_euclidean_best": c["joint_vs_euclidean_best"]} for c in cases}


def format_report(result: dict) -> str:
    lines = [f"arm benchmark: {result['meta']['machine']}, {result['meta']['date']}", "",
             "| case | reachable / candidates | method | views | coverage % | route s | path m | plan s "
             "| unreachable planned | colliding moves | detours |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in result["cases"]:
        for m in METHODS:
            f = c["methods"][m]
            lines.append(f"| {c['case']} | {c['reachable']} / {c['candidates']} | {m} | {f['views']} "
                         f"| {f['coverage']:.2f} | {f['route_seconds']:.2f} | {f['path_length']:.2f} "
                         f"| {f['plan_seconds']:.2f} | {f['unreachable_planned']} | {f['colliding_moves']} "
                         f"| {f['detours']} |")
    lines += ["", "| case | joint route vs Euclidean order (best IK branches) | IK s | checks s | plan s p50, "
              "empty cache | plan s p50, cached |", "|---|---:|---:|---:|---:|---:|"]
    for c in result["cases"]:
        lines.append(f"| {c['case']} | {100 * c['joint_vs_euclidean']:.1f} % faster "
                     f"({100 * c['joint_vs_euclidean_best']:.1f} %) | {c['ik_seconds']:.2f} "
                     f"| {c['check_seconds']:.2f} | {c['plan_seconds_cold']:.2f} "
                     f"| {c['plan_seconds_cached']:.2f} |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``tpvp bench arm``."""
    parser.add_argument("--case", action="append", choices=CASES, default=None, help="cases (default all)")
    parser.add_argument("--views", type=int, default=1000, metavar="N", help="candidates (default 1000)")
    parser.add_argument("--repeats", type=int, default=3, metavar="R", help="cached plans timed (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the Poisson-disk sample (default 0)")
    parser.add_argument("--deterministic", action="store_true", help="routing without the clock")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the result as JSON here")
    parser.add_argument("--markdown", type=Path, default=None, metavar="FILE", help="write the report here")


def run(args: argparse.Namespace) -> int:
    from tpvp.arm.robot import arm_available
    from tpvp.bench import cpu_count

    missing = arm_available()
    if missing:
        raise SystemExit(f"tpvp bench arm: {missing}")
    cases = [run_case(name, n_views=args.views, seed=args.seed, repeats=args.repeats,
                      deterministic=args.deterministic) for name in (args.case or CASES)]
    result = {"meta": {"command": "tpvp bench arm", "date": time.strftime("%Y-%m-%d"),
                       "machine": f"{platform.system()} {platform.machine()}, {cpu_count()} CPU cores"},
              "summary": summarise(cases), "cases": cases}
    report = format_report(result)
    print(report)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2, default=float))
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text("# Arm benchmark\n\nWritten by `tpvp bench arm`"
                                 f"{' --deterministic' if args.deterministic else ''}.\n\n{report}\n")
    return 0
