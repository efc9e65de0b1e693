"""The planning cycle on an arm: only reachable views are planned, and the route is in joint space.

:func:`plan_on_arm` runs, for one cycle:

1. the reachability of the view space (:func:`tpvp.arm.reach.reachability`, cached per robot,
   environment and space), the plant's prior and observation as the obstacle kept clear of;
2. the planning cycle (:func:`tpvp.cycle.plan_cycle`) with every unreachable view forbidden;
3. the route over the planned views (:func:`route_on_arm`): each view's IK solution and the order
   chosen together for the least time (``order="joint"``), or the views in the Euclidean path's
   order with each solution chosen for the least time (``order="euclidean"``); either way each
   move is checked against the environment and replaced by a collision-free one where needed.

The answer per view is its joint configuration and arrival time (seconds from the start), and
the route's total time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated, Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from tpvp.arm.environment import CollisionChecker, Environment, Pot
from tpvp.arm.moves import collision_free_route, plan_free_move
from tpvp.arm.reach import ReachConfig, Reachability, reachability
from tpvp.arm.robot import Robot, RobotConfig
from tpvp.arm.route import JointRoute, fixed_order_route
from tpvp.arm.timing import move_times
from tpvp.bounds import MAX_MAGNITUDE, REQUEST_TIME_LIMIT
from tpvp.errors import PlanningError

__all__ = ["ArmConfig", "ArmLeg", "ArmRequest", "ArmRoute", "PotSpec", "arm_answer", "arm_request", "bounding_sphere",
           "plan_on_arm", "plant_environment", "request_environment", "request_reach", "request_start", "robot_for",
           "route_on_arm"]

Order = Literal["joint", "euclidean"]
#: Longest URDF or SRDF text a request may carry.
MAX_XML_CHARS = 2_000_000


class ArmConfig(BaseModel):
    """Options of planning on an arm."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    reach: ReachConfig = Field(default_factory=ReachConfig)
    order: Order = Field("joint", description="'joint': order and IK branches chosen together for the least "
                         "time; 'euclidean': the camera positions' shortest path, then the branches.")
    euclidean_branches: Literal["nearest", "best"] = Field(
        "nearest", description="With order 'euclidean': each view's IK solution the quickest from the one "
        "before ('nearest', as a controller seeded by its current joints picks it), or the best for the whole "
        "order by dynamic programming ('best').")
    margin: float = Field(0.02, ge=0, le=1, description="Clearance kept from the plant and the pot, metres.")
    obstacle_resolution: float = Field(0.01, ge=0.001, le=1, description="Octree cell of the plant obstacle, m.")
    resolution_deg: float = Field(0.5, gt=0, le=45, description="Joint-space step of the moves' collision "
                                  "checks, degrees; for a rail its value in radians is metres (0.5 deg: 8.7 mm).")
    route_time_limit_s: Annotated[float, REQUEST_TIME_LIMIT] = Field(
        0.5, gt=0, le=MAX_MAGNITUDE, description="Routing time limit, seconds.")
    move_time_limit_s: Annotated[float, REQUEST_TIME_LIMIT] = Field(
        1.0, gt=0, le=MAX_MAGNITUDE, description="Time limit of one collision-free move's planning (OMPL), seconds.")
    rounds: int = Field(3, ge=1, le=10, description="Route re-solves with the detours' real times.")
    deterministic: bool = Field(False, description="Routing by greedy descent without the clock.")

    @property
    def resolution(self) -> float:
        """:attr:`resolution_deg` in radians, the moves' check step."""
        return float(np.deg2rad(self.resolution_deg))


@dataclass(frozen=True)
class ArmLeg:
    """One move: from ``source`` (None: the start configuration) to ``target``, ``seconds``,
    ``planner`` ("straight" or "ompl") and its joint ``waypoints (p, nq)`` both ends included."""

    source: str | None
    target: str
    seconds: float
    planner: str
    waypoints: np.ndarray


@dataclass(frozen=True)
class ArmRoute:
    """A route of the arm through views.

    Attributes:
        view_ids: The views in visiting order.
        configurations: (V, nq) joint configuration at each view.
        arrival: (V,) seconds from the start at which each view is reached.
        total_seconds: Time of the whole route.
        legs: The moves, one into each view.
        path_length: Distance the camera travels along the moves, metres.
        joint_names: Names of the joints of ``q``.
        order: "joint" or "euclidean"; method: the route solver's method.
        seconds: Wall time of routing and of the moves' checks and planning.
    """

    view_ids: tuple[str, ...]
    configurations: np.ndarray
    arrival: np.ndarray
    total_seconds: float
    legs: tuple[ArmLeg, ...]
    path_length: float
    joint_names: tuple[str, ...]
    order: str
    method: str
    seconds: float

    def summary(self) -> dict:
        """JSON-ready: per view id, configuration and arrival; totals; legs without waypoints."""
        return {
            "joint_names": list(self.joint_names),
            "views": [{"id": i, "configuration": [float(x) for x in q], "arrival_s": float(t)}
                      for i, q, t in zip(self.view_ids, self.configurations, self.arrival)],
            "total_seconds": float(self.total_seconds), "path_length": float(self.path_length),
            "legs": [{"source": leg.source, "target": leg.target, "seconds": float(leg.seconds),
                      "planner": leg.planner, "waypoints": len(leg.waypoints)} for leg in self.legs],
            "order": self.order, "method": self.method,
        }


def plant_environment(plant: np.ndarray, *, table_z: float | None = None, table: bool = True,
                      pot: Pot | None = None, others: Sequence[np.ndarray] = (), margin: float = 0.02,
                      resolution: float = 0.01) -> Environment:
    """The environment of a plant ``(N, 3)`` metres: the table top at ``table_z`` (default its
    lowest point; none with ``table=False``), the ``pot``, the plant and ``others`` (other plants)
    as obstacles kept ``margin`` away."""
    pts = np.asarray(plant, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"plant must be a non-empty (N, 3) array, got shape {pts.shape}")
    z = float(pts[:, 2].min()) if table_z is None else float(table_z)
    centre = pts.mean(axis=0)
    return Environment(table_z=z if table else None, table_center=(float(centre[0]), float(centre[1])), pot=pot,
                       obstacles=(pts, *others), margin=margin, obstacle_resolution=resolution)


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The centroid of ``points (N, 3)`` and their largest distance from it: what the line of
    sight aims at."""
    pts = np.asarray(points, dtype=np.float64)
    centre = pts.mean(axis=0)
    return centre, float(np.linalg.norm(pts - centre, axis=1).max())


def _reach_some(robot: Robot, checker: CollisionChecker, views, target, radius: float,
                config: ReachConfig) -> Reachability:
    """:func:`~tpvp.arm.reach.reachability`, raising PlanningError when no view is reachable."""
    reach = reachability(robot, checker, views, target=target, radius=radius, config=config)
    if not reach.reachable_ids:
        raise PlanningError(f"the robot reaches no view of the view space ({reach.counts()})")
    return reach


def route_on_arm(robot: Robot, checker: CollisionChecker, reach: Reachability, view_ids: Sequence[str], *,
                 start: np.ndarray | None = None, config: ArmConfig | None = None,
                 order: Order | None = None) -> ArmRoute:
    """The arm's route through ``view_ids`` from the configuration ``start (nq,)`` (None: from
    the first view reached). Raises PlanningError for a view the arm cannot reach (a route never
    holds one) and when no collision-free move is found."""
    config = config or ArmConfig()
    order = order or config.order
    ids = [str(i) for i in view_ids]
    unreachable = {i: r for i, r in reach.unreachable.items() if i in set(ids)}
    if unreachable:
        raise PlanningError(f"the arm cannot reach views {sorted(unreachable)} ({unreachable})")
    if not ids:
        return ArmRoute((), np.zeros((0, robot.nq)), np.zeros(0), 0.0, (), 0.0, robot.limits.names, order,
                        "trivial", 0.0)
    if start is not None:
        start = np.asarray(start, dtype=np.float64).reshape(-1)
        if start.shape != (robot.nq,):
            raise ValueError(f"start must have {robot.nq} joint values, got {start.shape[0]}")
        if not checker.valid(start[None])[0]:
            raise PlanningError("the start configuration is outside the joint limits or in collision")
    t0 = time.perf_counter()
    configs = [reach.configurations(i) for i in ids]
    resolution = config.resolution
    if order == "joint":
        route, moves = collision_free_route(
            configs, robot.limits, checker.valid, start=start, resolution=resolution,
            time_limit_s=config.route_time_limit_s, move_time_limit_s=config.move_time_limit_s,
            rounds=config.rounds, deterministic=config.deterministic)
    else:
        route, moves = _euclidean_route(robot, checker, configs, start, resolution, config)
    visited = [ids[v] for v in route.order]
    legs = tuple(ArmLeg(None if k == 0 else visited[k - 1], visited[k], float(m.seconds), m.planner, m.waypoints)
                 for k, m in enumerate(moves))
    length = sum(_camera_length(robot, leg.waypoints) for leg in legs)
    return ArmRoute(tuple(visited), np.asarray(route.configurations), np.asarray(route.arrival),
                    float(route.total_seconds), legs, float(length), robot.limits.names, order, route.method,
                    time.perf_counter() - t0)


def _euclidean_route(robot: Robot, checker: CollisionChecker, configs, start, resolution, config: ArmConfig):
    """The camera positions' shortest path (the planner's Euclidean path), the solutions chosen
    for it by :func:`fixed_order_route`, and each colliding move planned around."""
    from tpvp.path import PathConfig, route

    positions = np.array([robot.camera_poses(c[:1])[0, :3, 3] for c in configs])
    first = 0 if start is None else 1  # the start's camera position goes in front of the views'
    if first:
        positions = np.vstack([robot.camera_poses(start[None])[0, :3, 3], positions])
    path = route(positions, [str(k) for k in range(len(positions))], start=0 if first else None,
                 config=PathConfig(metric="euclidean", deterministic=config.deterministic,
                                   time_limit_s=config.route_time_limit_s))
    order = [int(n) - first for n in path.nodes if n >= first]
    if config.euclidean_branches == "best":
        fixed = fixed_order_route(configs, order, robot.limits, start=start)
    else:
        fixed = _nearest_branches(configs, order, robot.limits, start)
    return _free_moves(robot, checker, fixed, start, resolution, config)


def _nearest_branches(configs, order, limits, start):
    """``order`` with each view's configuration the quickest to reach from the one before (the
    first view's first one without a start): a controller solving each pose's IK seeded by
    its current joints."""
    t0 = time.perf_counter()
    here = None if start is None else np.asarray(start, dtype=np.float64)
    choice, chosen, legs = [], [], []
    for view in order:
        options = configs[view]
        if here is None:
            k, leg = 0, 0.0
        else:
            times = move_times(here[None], options, limits)[0]
            k = int(np.argmin(times))
            leg = float(times[k])
        choice.append(k)
        chosen.append(options[k])
        legs.append(leg)
        here = options[k]
    legs = np.asarray(legs)
    return JointRoute(tuple(order), tuple(choice), np.array(chosen), np.cumsum(legs), legs, float(legs.sum()),
                      "fixed_order", False, time.perf_counter() - t0)


def _free_moves(robot: Robot, checker: CollisionChecker, route, start, resolution, config: ArmConfig):
    """``route`` with each move checked and, where it collides, planned around; arrival times
    from the moves' real times."""
    from dataclasses import replace

    points = ([start] if start is not None else []) + list(route.configurations)
    moves = []
    if start is None:
        moves.append(plan_free_move(points[0], points[0], checker.valid, robot.limits, resolution=resolution))
    for a, b in zip(points, points[1:]):
        moves.append(plan_free_move(a, b, checker.valid, robot.limits, resolution=resolution,
                                    time_limit_s=config.move_time_limit_s))
    legs = np.array([m.seconds for m in moves])
    return replace(route, leg_seconds=legs, arrival=np.cumsum(legs), total_seconds=float(legs.sum())), moves


def _camera_length(robot: Robot, waypoints: np.ndarray, step: float = 0.01) -> float:
    """Camera travel (metres) along straight joint moves through ``waypoints (p, nq)``, sampled
    every ``step`` rad."""
    total = 0.0
    for a, b in zip(waypoints, waypoints[1:]):
        n = max(2, int(np.ceil(np.abs(b - a).max() / step)) + 1)
        q = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        p = robot.camera_poses(q)[:, :3, 3]
        total += float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    return total


def plan_on_arm(prior: np.ndarray | None, observation: np.ndarray, view_space, *, robot: Robot,
                environment: Environment | None = None, visited: Sequence[str] = (),
                start: np.ndarray | None = None, planner_config=None, config: ArmConfig | None = None,
                forbidden: Sequence[str] = (), order: Order | None = None):
    """One cycle planned for ``robot`` (see the module): ``(plan, route, reachability)``.

    ``environment`` defaults to :func:`plant_environment` of the prior and the observation with
    ``config.margin``; ``start`` defaults to the last visited view's first configuration.
    Raises PlanningError when the arm reaches no view of the space.
    """
    from tpvp.cycle import plan_cycle

    config = config or ArmConfig()
    plant = observation if prior is None else np.vstack([prior, observation])
    environment = environment or plant_environment(plant, margin=config.margin, resolution=config.obstacle_resolution)
    checker = CollisionChecker(robot, environment)
    reach = _reach_some(robot, checker, view_space, *bounding_sphere(plant), config.reach)
    # only the reachable candidates (and the visited views) are planned over
    allowed = (set(reach.reachable_ids) | set(visited)) - (set(forbidden) - set(visited))
    plan = plan_cycle(prior, observation, view_space.subset([i for i in view_space.ids if i in allowed]),
                      visited=visited, config=planner_config)
    if start is None and visited and visited[-1] in reach.reachable_ids:
        start = reach.configurations(visited[-1])[0]
    route = route_on_arm(robot, checker, reach, plan.view_ids, start=start, config=config, order=order)
    return plan, route, reach


class PotSpec(BaseModel):
    """The pot on a request: a cylinder of ``radius`` and ``height`` metres under ``center (x, y)``,
    standing on ``bottom`` (None: the table top)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    center: tuple[float, float]
    radius: float = Field(..., gt=0, le=MAX_MAGNITUDE)
    height: float = Field(..., gt=0, le=MAX_MAGNITUDE)
    bottom: float | None = Field(None, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE)


class ArmRequest(BaseModel):
    """The arm on a plan or path request: which robot, where it is now, what surrounds it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: RobotConfig = Field(..., description="A preset (ur5_table, ur5_rail, ur10_table) and/or a URDF "
                               "with its base pose, camera mount and rail.")
    start_configuration: tuple[float, ...] | None = Field(
        None, max_length=16, description="The joints now, radians (metres for a rail); default the current "
        "view's first configuration, else free.")
    table: bool = Field(True, description="A table top under the plant (plans) or at table_z (paths).")
    table_z: float | None = Field(None, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE,
                                  description="Table-top height, metres; default the plant's lowest point.")
    pot: PotSpec | None = None
    options: ArmConfig = Field(default_factory=ArmConfig)

    @field_validator("robot")
    @classmethod
    def _no_server_files(cls, robot: RobotConfig) -> RobotConfig:
        """A request names its URDF and SRDF as XML text or as example-robot-data's files, never
        as a path on the machine that plans it."""
        for name in ("urdf", "srdf"):
            value = getattr(robot, name)
            if value is not None and not value.lstrip().startswith(("<", "package://example-robot-data/")):
                raise ValueError(f"robot.{name} must be the XML text or a package://example-robot-data/ file, "
                                 "not a path on the server")
            if value is not None and len(value) > MAX_XML_CHARS:
                raise ValueError(f"robot.{name} is longer than {MAX_XML_CHARS} characters")
        return robot


def arm_request(value) -> ArmRequest | None:
    """A request's ``robot`` (an :class:`ArmRequest` or its fields as plain data) checked: its
    fields, its preset's name, its URDF's source; None for None (no robot).

    Raises:
        InputError: ``invalid_robot`` naming the first field that is wrong and why.
    """
    from pydantic import ValidationError

    from tpvp.errors import InputError

    if value is None:
        return None
    if isinstance(value, ArmRequest):
        request = value
    else:
        try:
            request = ArmRequest.model_validate(value)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in ("robot", *first["loc"]))
            raise InputError(f"{where}: {first['msg']}", code="invalid_robot") from None
    try:
        request.robot.resolved()
    except ValueError as exc:
        raise InputError(f"robot.robot: {exc}", code="invalid_robot") from None
    return request


_ROBOTS: dict[str, Robot] = {}


def robot_for(config: RobotConfig) -> Robot:
    """:func:`~tpvp.arm.robot.load_robot` of ``config``, loaded once per process (up to 8 robots)."""
    from tpvp.arm.robot import load_robot

    key = config.model_dump_json()
    if key not in _ROBOTS:
        if len(_ROBOTS) >= 8:
            _ROBOTS.pop(next(iter(_ROBOTS)))
        _ROBOTS[key] = load_robot(config)
    return _ROBOTS[key]


def request_environment(request: ArmRequest, plant: np.ndarray | None) -> Environment:
    """The environment of a request: the table (at ``table_z`` or the plant's lowest point), the
    pot, and the plant kept ``options.margin`` away (none for a path without a plant)."""
    options = request.options
    has_plant = plant is not None and len(plant) > 0
    z = request.table_z
    if z is None and has_plant:
        z = float(np.asarray(plant, dtype=np.float64)[:, 2].min())
    if request.table and z is None:
        raise ValueError("robot.table_z is needed for a table without a plant (or set robot.table false)")
    pot = None
    if request.pot is not None:
        bottom = request.pot.bottom if request.pot.bottom is not None else z
        if bottom is None:
            raise ValueError("robot.pot.bottom is needed without a table")
        pot = Pot(tuple(request.pot.center), float(bottom), request.pot.height, request.pot.radius)
    if has_plant:
        return plant_environment(plant, table_z=z, table=request.table, pot=pot, margin=options.margin,
                                 resolution=options.obstacle_resolution)
    return Environment(table_z=z if request.table else None, pot=pot, margin=options.margin,
                       obstacle_resolution=options.obstacle_resolution)


def request_reach(request: ArmRequest, views, plant: np.ndarray | None, *, target=None, radius: float | None = None):
    """``(robot, checker, reachability)`` of a request's arm over ``views``. The line of sight aims
    at ``target``/``radius`` or else ``plant``'s bounding sphere; with neither it is not checked.

    Raises:
        InputError: ``arm_unavailable`` where the ``arm`` extra is not installed.
        ValueError: A robot that does not load (see :func:`~tpvp.arm.robot.load_robot`), a start
            configuration of the wrong length.
        PlanningError: The robot reaches none of ``views``.
    """
    from tpvp.arm.robot import arm_available
    from tpvp.errors import InputError

    missing = arm_available()
    if missing:
        raise InputError(f"robot: {missing}", code="arm_unavailable")
    try:
        robot = robot_for(request.robot.resolved())
    except ValueError as exc:
        raise InputError(f"robot.robot: {exc}", code="invalid_robot") from None
    if request.start_configuration is not None and len(request.start_configuration) != robot.nq:
        raise ValueError(f"robot.start_configuration has {len(request.start_configuration)} values for a robot "
                         f"of {robot.nq} joints ({list(robot.limits.names)})")
    checker = CollisionChecker(robot, request_environment(request, plant))
    options = request.options
    if target is None and plant is not None and len(plant):
        target, radius = bounding_sphere(plant)
    reach_options = options.reach
    if target is None:
        reach_options = reach_options.model_copy(update={"line_of_sight": False})
        target, radius = np.zeros(3), 0.0
    return robot, checker, _reach_some(robot, checker, views, target, float(radius), reach_options)


def arm_answer(route: ArmRoute, reach: Reachability) -> dict:
    """What a plan or path answers of the arm: the route's summary, the reachability's counts
    and seconds, and the unreachable views with their reasons."""
    return {**route.summary(), "reachability": {k: v for k, v in reach.summary().items() if k != "unreachable"},
            "unreachable": reach.unreachable}


def request_start(request: ArmRequest, reach: Reachability, current_view: str | None) -> np.ndarray | None:
    """The route's start: the request's configuration, else the current view's first one."""
    if request.start_configuration is not None:
        return np.asarray(request.start_configuration, dtype=np.float64)
    if current_view is not None and current_view in set(reach.reachable_ids):
        return reach.configurations(current_view)[0]
    return None
