"""Collision-free joint-space moves and routes for an arm.

Validity is a callback ``valid(q (m, n)) -> (m,) bool``: True where a configuration is collision
free and within the joint limits (tpvp.arm.environment builds one from the robot model; tests use
toy obstacles in joint space). Nothing here knows of the robot model.

* :func:`check_move` samples the straight joint segment densely enough that consecutive samples
  are at most ``resolution`` apart in every joint (the max-norm), both ends included.
* :func:`plan_free_move` keeps the straight move when it is free and otherwise plans with OMPL's
  RRT-Connect in the box of the joint limits, shortens the path (OMPL's shortcutting, then the
  farthest free waypoint from each), and accepts it only after every segment of the result passed
  :func:`check_move` at ``resolution``.
* :func:`collision_free_route` alternates between the joint-space route (tpvp.arm.route) and the
  moves of its legs: a colliding leg gets a planned detour whose time goes onto that arc, and the
  route is solved again, so it may reorder around the obstacle instead.

OMPL's own motion checks use the Euclidean joint distance, never smaller than the max-norm, so
its checks are at least as dense as :func:`check_move`'s.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tpvp.arm.route import START, JointRoute, joint_route
from tpvp.arm.timing import JointLimits, move_time, via_time
from tpvp.errors import MotionPlanningError

__all__ = ["FreeMove", "MoveCheck", "Validity", "check_move", "collision_free_route", "plan_free_move"]

#: ``valid(q (m, n)) -> (m,) bool``, True = collision free and within the joint limits.
Validity = Callable[[np.ndarray], np.ndarray]

#: States handed to ``valid`` at once by :func:`check_move` (it stops at the first chunk that collides).
_CHUNK = 256

#: Attempts of :func:`plan_free_move` with OMPL's checking resolution halved each time, should a
#: planned path fail the re-check at ``resolution`` (an obstacle thinner than OMPL's steps).
_ATTEMPTS = 3

#: Seconds standing for an arc that no free move was found for (no route takes it while another
#: exists).
_BLOCKED_SECONDS = 1e6


@dataclass(frozen=True)
class MoveCheck:
    """The check of one straight joint segment.

    Attributes:
        free: True when every sample is valid.
        first_collision: The fraction in [0, 1] along the segment of the first invalid sample, or
            None when free.
        samples: The number of samples the segment needs at the resolution (both ends included;
            1 for no motion); fewer are evaluated when it collides early.
    """

    free: bool
    first_collision: float | None
    samples: int


@dataclass(frozen=True, eq=False)  # eq=False: array field
class FreeMove:
    """A collision-free move through joint-space waypoints, stopping at each.

    Attributes:
        waypoints: (p, n) float64, both ends included (p = 2 for a straight move).
        seconds: Time of the move, :func:`tpvp.arm.timing.via_time` of the waypoints.
        planner: ``"straight"`` or ``"ompl"`` (RRT-Connect, shortened).
        planning_seconds: Wall-clock time spent finding it.
    """

    waypoints: np.ndarray
    seconds: float
    planner: str
    planning_seconds: float


def check_move(qa: np.ndarray, qb: np.ndarray, valid: Validity, *, resolution: float) -> MoveCheck:
    """Check the straight segment from ``qa (n,)`` to ``qb (n,)`` at ``resolution`` (radians, or
    metres for a prismatic joint: the largest step of any joint between consecutive samples).

    Raises:
        ValueError: On mismatched or non-finite ends, a resolution that is not > 0, or a
            ``valid`` that does not return one bool per state.
    """
    qa, qb = _pair(qa, qb)
    resolution = _positive(resolution, "resolution")
    span = float(np.max(np.abs(qb - qa))) if qa.size else 0.0
    segments = int(np.ceil(span / resolution)) if span > 0 else 0
    fractions = np.linspace(0.0, 1.0, segments + 1) if segments else np.zeros(1)
    for lo in range(0, len(fractions), _CHUNK):
        t = fractions[lo:lo + _CHUNK]
        ok = _call_valid(valid, qa[None, :] + t[:, None] * (qb - qa)[None, :])
        if not ok.all():
            return MoveCheck(False, float(t[np.argmin(ok)]), len(fractions))
    return MoveCheck(True, None, len(fractions))


def plan_free_move(qa: np.ndarray, qb: np.ndarray, valid: Validity, limits: JointLimits, *, resolution: float,
                   time_limit_s: float = 1.0, seed: int = 0) -> FreeMove:
    """A collision-free move from ``qa (n,)`` to ``qb (n,)``: the straight move when it is free,
    else OMPL RRT-Connect in the box of ``limits``, shortened and re-checked segment by segment.

    Args:
        qa, qb: (n,) start and goal configurations, radians (metres for a prismatic joint).
        valid: The validity callback (module docstring).
        limits: The joint box of the planner and the move times.
        resolution: Largest joint step between checked states, radians (:func:`check_move`).
        time_limit_s: Seconds for planning and shortening together.
        seed: OMPL's random seed is set to ``seed + 1`` (OMPL takes no 0) before planning. It is
            process-wide: the same call in the same state gives the same path.

    Raises:
        ValueError: On bad arguments (as :func:`check_move`, a non-positive time limit).
        MotionPlanningError: When ``qa`` or ``qb`` is invalid (or outside the joint box while
            the straight move collides), or no free move is found in the time limit.
    """
    t0 = time.perf_counter()
    qa, qb = _pair(qa, qb, limits.dof)
    resolution = _positive(resolution, "resolution")
    time_limit_s = _positive(time_limit_s, "time_limit_s")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    ends = _call_valid(valid, np.stack([qa, qb]))
    for ok, name, q in ((ends[0], "start", qa), (ends[1], "goal", qb)):
        if not ok:
            raise MotionPlanningError(f"the {name} configuration {_show(q)} of the move from {_show(qa)} to "
                                      f"{_show(qb)} is invalid (in collision or outside the joint limits)")
    if check_move(qa, qb, valid, resolution=resolution).free:
        return FreeMove(np.stack([qa, qb]), move_time(qa, qb, limits), "straight", time.perf_counter() - t0)
    for name, q in (("start", qa), ("goal", qb)):
        if not limits.contains(q):
            raise MotionPlanningError(f"the {name} configuration {_show(q)} lies outside the joint limits, "
                                      "the box the planner searches")
    deadline = t0 + time_limit_s
    for attempt in range(_ATTEMPTS):
        left = deadline - time.perf_counter()
        if left <= 0:
            break
        path = _rrt_connect(qa, qb, valid, limits, resolution / 2**attempt, left, int(seed) + attempt)
        if path is None:  # no path in the time left: a finer attempt would not find one either
            break
        path = _farthest_free(path, valid, resolution)
        if all(check_move(a, b, valid, resolution=resolution).free for a, b in itertools.pairwise(path)):
            return FreeMove(path, via_time(path, limits), "ompl", time.perf_counter() - t0)
    raise MotionPlanningError(f"no collision-free move from {_show(qa)} to {_show(qb)} found in "
                              f"{time_limit_s:g} s")


def collision_free_route(
    configs: Sequence[np.ndarray],
    limits: JointLimits,
    valid: Validity,
    *,
    start: np.ndarray | None = None,
    resolution: float,
    time_limit_s: float = 1.0,
    move_time_limit_s: float = 1.0,
    rounds: int = 3,
    deterministic: bool = False,
) -> tuple[JointRoute, tuple[FreeMove, ...]]:
    """The fastest route through the views (:func:`tpvp.arm.route.joint_route`) whose every leg
    is a collision-free move.

    Configurations that ``valid`` rejects are dropped first. Then, up to ``rounds`` times: solve
    the route with the times known so far (straight move times for arcs not yet checked), check
    each of its legs (from ``start`` into the first view included), plan a detour for each leg
    that collides and put the detour's time (or a prohibitive one when none is found) on that
    arc. The loop ends early when a route uses only arcs already timed, or when every leg of a
    route is a free straight move (no arc's cost changed): the solver then saw its true time. The
    fastest route whose legs are all free is returned.

    Args:
        configs: Per view its (k_i, n) configurations, as for ``joint_route``.
        limits: Joint limits (move times, the planner's box).
        valid: The validity callback (module docstring).
        start: (n,) the robot's current configuration, or None to begin at the best view.
        resolution: Collision-check resolution, radians (:func:`check_move`).
        time_limit_s: Routing time limit of each route solve, seconds.
        move_time_limit_s: Planning time limit of each detour, seconds.
        rounds: Most route solves (>= 1).
        deterministic: Routing by greedy descent (``joint_route``); the detours are seeded by
            their order of planning either way.

    Returns:
        ``(route, moves)``: the route, its ``choice`` indexing the given ``configs``, its legs and
        arrival times those of ``moves`` (one per leg, in order: ``len(order)`` with a start,
        one fewer without); ``route.seconds`` is the wall time of the whole loop and
        ``route.optimal`` is True only when an exact solve saw the true time of every leg (straight
        move times never exceed a detour's).

    Raises:
        ValueError: On bad arguments.
        MotionPlanningError: When the start or every configuration of a view is invalid, or no
            route with free legs all through is found.
    """
    t0 = time.perf_counter()
    resolution = _positive(resolution, "resolution")
    if int(rounds) < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    kept, original = _valid_configurations(configs, limits, valid)
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (limits.dof,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start must be a finite ({limits.dof},) configuration, got shape {start.shape}")
        if not _call_valid(valid, start[None, :])[0]:
            raise MotionPlanningError(f"the start configuration {_show(start)} is invalid (in collision or "
                                      "outside the joint limits)")
    moves: dict[tuple[int, int, int, int], FreeMove | None] = {}
    pair_cost: dict[tuple[int, int, int, int], float] = {}
    best: tuple[float, JointRoute, list[FreeMove]] | None = None
    converged = False
    for _ in range(int(rounds)):
        route = joint_route(kept, limits, start=start, time_limit_s=time_limit_s, deterministic=deterministic,
                            pair_cost=pair_cost)
        arcs = _arcs(route, start is not None)
        converged = all(arc in moves for arc in arcs)
        detoured = False
        for arc in arcs:
            if arc not in moves:
                moves[arc] = _leg_move(arc, kept, start, valid, limits, resolution, move_time_limit_s,
                                       seed=len(moves))
                pair_cost[arc] = _BLOCKED_SECONDS if moves[arc] is None else moves[arc].seconds
                detoured |= moves[arc] is None or moves[arc].planner != "straight"
        legs = [moves[arc] for arc in arcs]
        if all(leg is not None for leg in legs):
            total = float(sum(leg.seconds for leg in legs))
            if best is None or total < best[0]:
                best = (total, route, legs)
        # every leg straight: the solver saw this route's true time, and a new solve would see
        # the same arc costs it has just searched
        if converged or not detoured:
            converged = converged or route.optimal
            break
    if best is None:
        raise MotionPlanningError(f"no route through the {len(kept)} views with collision-free moves all through "
                                  f"was found in {rounds} rounds")
    _, chosen, legs = best
    # Converged after an exact solve: every other route is at least as slow (its unchecked arcs at
    # their straight times, lower bounds of any detour), so the fastest one kept is optimal too.
    optimal = converged and route.optimal
    return _timed(chosen, legs, original, start is not None, optimal, time.perf_counter() - t0), tuple(legs)


def _rrt_connect(qa: np.ndarray, qb: np.ndarray, valid: Validity, limits: JointLimits, resolution: float,
                 time_limit_s: float, seed: int) -> np.ndarray | None:
    """RRT-Connect from ``qa`` to ``qb`` in the joint box, shortened by OMPL: (p, n) waypoints, or
    None when no exact solution is found in ``time_limit_s``."""
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    n = limits.dof
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # OMPL logs to stderr; failures here come back as None
    try:
        ou.RNG.setSeed(seed + 1)
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for j in range(n):
            bounds.setLow(j, float(limits.lower[j]))
            bounds.setHigh(j, float(limits.upper[j]))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(
            lambda state: bool(_call_valid(valid, np.array([[state[j] for j in range(n)]]))[0]))
        info = setup.getSpaceInformation()
        # OMPL's motion checks step by a fraction of the space's extent (Euclidean distance).
        fraction = min(max(resolution / space.getMaximumExtent(), 1e-9), 0.5)
        info.setStateValidityCheckingResolution(fraction)
        a, b = space.allocState(), space.allocState()
        for j in range(n):
            a[j], b[j] = float(qa[j]), float(qb[j])
        setup.setStartAndGoalStates(a, b)
        setup.setPlanner(og.RRTConnect(info))
        t0 = time.perf_counter()
        setup.solve(time_limit_s)
        if not setup.haveExactSolutionPath():
            return None
        path = setup.getSolutionPath()
        simplifier = og.PathSimplifier(info)
        left = time_limit_s - (time.perf_counter() - t0)
        for _ in range(3 if left > 0 else 0):  # rope shortcutting, then dropping vertices
            changed = simplifier.ropeShortcutPath(path)
            changed = simplifier.reduceVertices(path) or changed
            if not changed:
                break
        states = np.array([[path.getState(i)[j] for j in range(n)] for i in range(path.getStateCount())])
    finally:
        ou.setLogLevel(level)
    states[0], states[-1] = qa, qb  # exactly the requested ends
    return states


def _farthest_free(path: np.ndarray, valid: Validity, resolution: float) -> np.ndarray:
    """From each waypoint straight on to the farthest later one the straight move reaches freely
    (the next one when none does; the caller re-checks every segment)."""
    keep, i = [0], 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not check_move(path[i], path[j], valid, resolution=resolution).free:
            j -= 1
        keep.append(j)
        i = j
    return path[keep]


def _leg_move(arc, kept, start, valid, limits, resolution, time_limit_s, *, seed: int) -> FreeMove | None:
    va, sa, vb, sb = arc
    qa = start if va == START else kept[va][sa]
    try:
        return plan_free_move(qa, kept[vb][sb], valid, limits, resolution=resolution, time_limit_s=time_limit_s,
                              seed=seed)
    except MotionPlanningError:
        return None


def _arcs(route: JointRoute, has_start: bool) -> list[tuple[int, int, int, int]]:
    """The ``pair_cost`` keys of the route's legs, from the start into the first view included."""
    nodes = list(zip(route.order, route.choice))
    if has_start:
        nodes = [(START, 0)] + nodes
    return [(a[0], a[1], b[0], b[1]) for a, b in itertools.pairwise(nodes)]


def _timed(route: JointRoute, legs: list[FreeMove], original: list[np.ndarray], has_start: bool, optimal: bool,
           seconds: float) -> JointRoute:
    """``route`` with its choices in the caller's indices and its times those of ``legs``."""
    times = np.array([leg.seconds for leg in legs], dtype=np.float64)
    leg_seconds = times if has_start else np.concatenate([[0.0], times])[:len(route.order)]
    choice = tuple(int(original[v][c]) for v, c in zip(route.order, route.choice))
    return JointRoute(route.order, choice, route.configurations, np.cumsum(leg_seconds), leg_seconds,
                      float(leg_seconds.sum()), route.method, bool(optimal), float(seconds), 0.0)


def _valid_configurations(configs, limits: JointLimits, valid: Validity) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each view's valid configurations and their indices among the given ones."""
    kept, original = [], []
    for i, c in enumerate(configs):
        c = np.asarray(c, dtype=np.float64)
        if c.ndim == 1:
            c = c[None, :]
        if c.ndim != 2 or c.shape[1] != limits.dof or len(c) == 0 or not np.all(np.isfinite(c)):
            raise ValueError(f"configs[{i}] must be a non-empty finite (k, {limits.dof}) array, got shape {c.shape}")
        ok = _call_valid(valid, c)
        if not ok.any():
            raise MotionPlanningError(f"every configuration of view {i} is invalid (in collision or outside the "
                                      "joint limits)")
        kept.append(c[ok])
        original.append(np.flatnonzero(ok))
    return kept, original


def _call_valid(valid: Validity, q: np.ndarray) -> np.ndarray:
    ok = np.asarray(valid(q))
    if ok.shape != (len(q),):
        raise ValueError(f"valid must return one bool per state, shape ({len(q)},), got {ok.shape}")
    return ok.astype(bool)


def _pair(qa, qb, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    qa = np.asarray(qa, dtype=np.float64)
    qb = np.asarray(qb, dtype=np.float64)
    if qa.ndim != 1 or qa.shape != qb.shape or (n is not None and qa.shape != (n,)):
        want = f"({n},)" if n is not None else "(n,)"
        raise ValueError(f"qa and qb must both have shape {want}, got {qa.shape} and {qb.shape}")
    if not (np.all(np.isfinite(qa)) and np.all(np.isfinite(qb))):
        raise ValueError("qa and qb must be finite")
    return qa, qb


def _positive(value, name: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value}")
    return value


def _show(q: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.asarray(q).ravel()) + "]"
