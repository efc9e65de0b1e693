"""Joint-space route: the fastest order through the views, each at one of its IK solutions.

A view seen by an arm can usually be reached by several joint configurations (elbow up or
down, wrist flipped, a rail position): ``configs[i]`` holds the ``(k_i, n)`` solutions of view
``i``. Visiting every view once at one of its configurations in the least time is a generalised
travelling-salesman problem (GTSP) over the ``N = sum k_i`` (view, solution) nodes, with the arc
cost the time of the move (:func:`tpvp.arm.timing.move_times`, or any ``costs`` callable).

* Small instances (up to ``exact_max_views`` views and ``2^V N^2`` within a few million) are
  solved exactly by Held-Karp dynamic programming over (set of views visited, last node).
* Larger ones go to OR-Tools routing, as :mod:`tpvp.path` does for camera positions: one node
  per (view, solution), ``AddDisjunction(nodes of the view, penalty, 1)`` per view with a penalty
  no route pays for skipping, the start node (or a virtual start at zero cost) and a dummy end at
  zero cost for an open path; arcs in integer microseconds; guided local search to the clock, or
  greedy descent without it (``deterministic``). The configurations along the order OR-Tools
  returns are then re-chosen exactly (:func:`fixed_order_route`'s dynamic programme), which
  never makes the route slower. Should routing return nothing, nearest neighbour over the views
  stands in.

``pair_cost`` replaces single arcs, e.g. by the real time of a detour around an obstacle
(tpvp.arm.moves); its keys are ``(view_a, solution_a, view_b, solution_b)`` with view
:data:`START` (-1), solution 0, for the start configuration.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tpvp.arm.timing import JointLimits, move_times
from tpvp.errors import SolverError

__all__ = ["START", "Costs", "JointRoute", "fixed_order_route", "joint_route"]

#: The view index of the start configuration in ``pair_cost`` keys.
START = -1

#: ``costs(A (m, n), B (k, n)) -> (m, k)`` seconds of the moves between the rows.
Costs = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: Routing needs integer arc costs: seconds are scaled to microseconds.
_ROUTING_SCALE = 1_000_000

#: Largest 2^V N^2 (views V, nodes N) that Held-Karp takes (a few tens of milliseconds).
_EXACT_BUDGET = 1 << 24


@dataclass(frozen=True, eq=False)  # eq=False: array fields
class JointRoute:
    """A route through the views, each at one chosen configuration.

    Attributes:
        order: View indices in visiting order (every view once).
        choice: Per visited view, the index of its chosen row of ``configs[view]``.
        configurations: (V, n) float64, the chosen configuration of each visited view, in order.
        arrival: (V,) seconds from the start at which each view is reached (the first view at
            ``leg_seconds[0]``, 0 without a start).
        leg_seconds: (V,) seconds of the move into each view; the first from the start, 0 when
            there is no start.
        total_seconds: Seconds of the whole route (``return_seconds`` included).
        method: ``"trivial"`` (at most one view), ``"exact"`` (Held-Karp), ``"routing"``
            (OR-Tools), ``"nearest_neighbour"`` (routing's fallback) or ``"fixed_order"``.
        optimal: True when no faster route exists under the costs (exact, trivial, and a fixed
            order's configurations).
        seconds: Wall-clock time of the solve.
        return_seconds: Seconds of the move from the last view back to the start (0 for an open
            route).
    """

    order: tuple[int, ...]
    choice: tuple[int, ...]
    configurations: np.ndarray
    arrival: np.ndarray
    leg_seconds: np.ndarray
    total_seconds: float
    method: str
    optimal: bool
    seconds: float
    return_seconds: float = 0.0

    def summary(self) -> dict:
        """Plain, JSON-ready data: every field, arrays as (nested) lists."""
        return {"order": list(self.order), "choice": list(self.choice),
                "configurations": self.configurations.tolist(), "arrival": self.arrival.tolist(),
                "leg_seconds": self.leg_seconds.tolist(), "total_seconds": float(self.total_seconds),
                "return_seconds": float(self.return_seconds), "method": self.method,
                "optimal": bool(self.optimal), "seconds": float(self.seconds)}


@dataclass(frozen=True, eq=False)
class _Problem:
    """The GTSP: ``N`` nodes (view, solution) and one more, index ``N``, for the start.

    ``arcs (N + 1, N + 1)`` seconds: ``arcs[N, u]`` from the start (0 for a virtual start),
    ``arcs[u, N]`` back to it (used only when ``closed``).
    """

    configs: tuple[np.ndarray, ...]
    node_view: np.ndarray  # (N,) int
    node_solution: np.ndarray  # (N,) int
    nodes_of: tuple[np.ndarray, ...]  # per view, its node indices
    arcs: np.ndarray
    closed: bool
    dof: int

    @property
    def views(self) -> int:
        return len(self.configs)

    @property
    def nodes(self) -> int:
        return len(self.node_view)


def joint_route(
    configs: Sequence[np.ndarray],
    limits: JointLimits,
    *,
    start: np.ndarray | None = None,
    return_to_start: bool = False,
    time_limit_s: float = 1.0,
    deterministic: bool = False,
    costs: Costs | None = None,
    pair_cost: Mapping[tuple[int, int, int, int], float] | None = None,
    exact_max_views: int = 10,
) -> JointRoute:
    """The fastest route visiting every view once at one of its configurations.

    Args:
        configs: Per view a (k_i, n) array of its joint configurations (IK solutions), k_i >= 1,
            radians (metres for a prismatic joint), within ``limits``; a (n,) array is one
            solution.
        limits: The arm's joint limits (n joints); the default costs are their move times.
        start: (n,) the robot's current configuration; None lets the route begin at whichever
            view is best.
        return_to_start: Close the route at ``start`` (needs ``start``).
        time_limit_s: OR-Tools routing time limit, seconds (guided local search runs to it).
        deterministic: Greedy descent to a local minimum instead of guided local search against
            the clock: the same input gives the same route under any load.
        costs: ``costs(A (m, n), B (k, n)) -> (m, k)`` seconds; default
            :func:`tpvp.arm.timing.move_times` with ``limits``.
        pair_cost: ``{(view_a, solution_a, view_b, solution_b): seconds}`` replacing single arcs;
            view :data:`START`, solution 0, is the start.
        exact_max_views: Held-Karp up to this many views (when ``2^V N^2`` is within a few
            million); 0 always routes.

    Returns:
        A :class:`JointRoute` whose times come from the same (overridden) costs.

    Raises:
        ValueError: An empty, non-finite or wrongly shaped configuration array, one outside the
            limits, a bad ``start``, ``pair_cost`` key or time limit.
        SolverError: When routing (deterministic) finds no route or one that misses a view.
    """
    t0 = time.perf_counter()
    if not (np.isfinite(time_limit_s) and time_limit_s > 0):
        raise ValueError(f"time_limit_s must be a finite number > 0, got {time_limit_s!r}")
    if return_to_start and start is None:
        raise ValueError("return_to_start needs a start configuration")
    problem = _problem(configs, limits, start, return_to_start, costs, pair_cost)
    if problem.views <= 1:
        nodes, method, optimal = _trivial(problem), "trivial", True
    elif problem.views <= exact_max_views and (1 << problem.views) * problem.nodes**2 <= _EXACT_BUDGET:
        nodes, method, optimal = _held_karp(problem), "exact", True
    else:
        nodes, method = _routing(problem, time_limit_s=float(time_limit_s), deterministic=deterministic)
        nodes, optimal = _best_choice(problem, [int(problem.node_view[u]) for u in nodes]), False
    return _route(problem, nodes, method, optimal, time.perf_counter() - t0)


def fixed_order_route(
    configs: Sequence[np.ndarray],
    order: Sequence[int],
    limits: JointLimits,
    *,
    start: np.ndarray | None = None,
    return_to_start: bool = False,
    costs: Costs | None = None,
    pair_cost: Mapping[tuple[int, int, int, int], float] | None = None,
) -> JointRoute:
    """The views in the given ``order`` (a permutation of all of them), each at the configuration
    that makes the whole route fastest (exact dynamic programming along the chain, O(sum k_i
    k_(i+1))). Arguments as :func:`joint_route`; ``method`` is ``"fixed_order"`` and ``optimal``
    says the choice is optimal for that order.

    This times, say, the order of the camera-position path (tpvp.path) in joint space.
    """
    t0 = time.perf_counter()
    if return_to_start and start is None:
        raise ValueError("return_to_start needs a start configuration")
    problem = _problem(configs, limits, start, return_to_start, costs, pair_cost)
    order = [int(v) for v in order]
    if sorted(order) != list(range(problem.views)):
        raise ValueError(f"order must be a permutation of the {problem.views} view indices, got {order}")
    nodes = _best_choice(problem, order) if order else []
    return _route(problem, nodes, "fixed_order", True, time.perf_counter() - t0)


def _problem(configs, limits: JointLimits, start, closed: bool, costs: Costs | None, pair_cost) -> _Problem:
    """Validate the inputs and build the arc matrix (overrides applied)."""
    if not isinstance(limits, JointLimits):
        raise ValueError(f"limits must be a JointLimits, got {type(limits).__name__}")
    n = limits.dof
    checked = []
    for i, c in enumerate(configs):
        c = np.asarray(c, dtype=np.float64)
        if c.ndim == 1 and c.shape == (n,):
            c = c[None, :]
        if c.ndim != 2 or c.shape[1] != n:
            raise ValueError(f"configs[{i}] must have shape (k, {n}), got {c.shape}")
        if len(c) == 0:
            raise ValueError(f"configs[{i}] is empty: every view needs at least one configuration")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"configs[{i}] must be finite")
        outside = np.flatnonzero(~limits.contains(c))
        if outside.size:
            raise ValueError(f"configs[{i}][{outside[0]}] lies outside the joint limits")
        checked.append(c)
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (n,):
            raise ValueError(f"start must have shape ({n},), got {start.shape}")
        if not np.all(np.isfinite(start)):
            raise ValueError("start must be finite")
    sizes = [len(c) for c in checked]
    node_view = np.repeat(np.arange(len(checked)), sizes).astype(np.int64)
    node_solution = np.concatenate([np.arange(k) for k in sizes]).astype(np.int64) if sizes else node_view
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    nodes_of = tuple(np.arange(offsets[v], offsets[v + 1]) for v in range(len(checked)))
    q = np.concatenate(checked) if checked else np.zeros((0, n))
    cost = costs if costs is not None else (lambda a, b: move_times(a, b, limits))
    arcs = np.zeros((len(q) + 1, len(q) + 1))
    if len(q):
        arcs[:-1, :-1] = _cost_block(cost, q, q, "costs(configs, configs)")
        if start is not None:
            arcs[-1, :-1] = _cost_block(cost, start[None, :], q, "costs(start, configs)")[0]
            if closed:
                arcs[:-1, -1] = _cost_block(cost, q, start[None, :], "costs(configs, start)")[:, 0]
    if pair_cost:
        for key, seconds in pair_cost.items():
            arcs[_pair_node(key[:2], offsets, sizes, start), _pair_node(key[2:], offsets, sizes, start)] = \
                _seconds(seconds, key)
    arcs.setflags(write=False)
    return _Problem(tuple(checked), node_view, node_solution, nodes_of, arcs, bool(closed), n)


def _cost_block(cost: Costs, a: np.ndarray, b: np.ndarray, what: str) -> np.ndarray:
    out = np.asarray(cost(a, b), dtype=np.float64)
    if out.shape != (len(a), len(b)):
        raise ValueError(f"{what} must return shape {(len(a), len(b))}, got {out.shape}")
    if not np.all(np.isfinite(out)) or np.any(out < 0):
        raise ValueError(f"{what} must return finite seconds >= 0")
    return out


def _pair_node(key: tuple, offsets: np.ndarray, sizes: list[int], start) -> int:
    """The arc-matrix index of ``(view, solution)`` of a ``pair_cost`` key."""
    if len(key) != 2:
        raise ValueError(f"pair_cost keys must be (view_a, solution_a, view_b, solution_b), got {key!r}")
    view, solution = int(key[0]), int(key[1])
    if view == START:
        if start is None or solution != 0:
            raise ValueError(f"pair_cost names the start as ({START}, 0), and only with a start; got {key!r}")
        return int(offsets[-1])
    if not (0 <= view < len(sizes) and 0 <= solution < sizes[view]):
        raise ValueError(f"pair_cost names no configuration: {key!r}")
    return int(offsets[view] + solution)


def _seconds(value, key) -> float:
    value = float(value)
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"pair_cost[{key!r}] must be finite seconds >= 0, got {value}")
    return value


def _route(p: _Problem, nodes: Sequence[int], method: str, optimal: bool, seconds: float) -> JointRoute:
    """The :class:`JointRoute` of node sequence ``nodes``, timed by the problem's arcs."""
    nodes = np.asarray(nodes, dtype=np.int64)
    s = p.nodes
    legs = p.arcs[np.concatenate([[s], nodes[:-1]]), nodes] if len(nodes) else np.zeros(0)
    back = float(p.arcs[nodes[-1], s]) if p.closed and len(nodes) else 0.0
    configurations = (np.array([p.configs[p.node_view[u]][p.node_solution[u]] for u in nodes])
                      if len(nodes) else np.zeros((0, p.dof)))
    return JointRoute(tuple(int(p.node_view[u]) for u in nodes), tuple(int(p.node_solution[u]) for u in nodes),
                      configurations, np.cumsum(legs), legs.copy(), float(legs.sum() + back), method,
                      bool(optimal), float(seconds), back)


def _trivial(p: _Problem) -> list[int]:
    if p.views == 0:
        return []
    nodes = p.nodes_of[0]
    total = p.arcs[p.nodes, nodes] + (p.arcs[nodes, p.nodes] if p.closed else 0.0)
    return [int(nodes[np.argmin(total)])]


def _held_karp(p: _Problem) -> list[int]:
    """Exact GTSP by dynamic programming: ``best[S, u]`` is the fastest route from the start
    through the view set ``S`` (a bit mask) ending at node ``u`` of a view in ``S``; all masks of
    one size are relaxed at once, view by view. O(2^V N^2) time, O(2^V N) memory."""
    views, s, arcs = p.views, p.nodes, p.arcs
    inner = arcs[:s, :s]
    best = np.full((1 << views, s), np.inf)
    parent = np.full((1 << views, s), -1, dtype=np.int64)
    for v, nodes in enumerate(p.nodes_of):
        best[1 << v, nodes] = arcs[s, nodes]
    masks = np.arange(1 << views)
    size = np.array([(m).bit_count() for m in masks])
    for count in range(2, views + 1):
        for v, nodes in enumerate(p.nodes_of):
            rows = masks[(size == count) & ((masks >> v) & 1 == 1)]
            cand = best[rows ^ (1 << v)][:, :, None] + inner[None, :, nodes]  # (q, N, k_v)
            arg = np.argmin(cand, axis=1)  # (q, k_v): the previous node
            best[rows[:, None], nodes[None, :]] = np.take_along_axis(cand, arg[:, None, :], axis=1)[:, 0, :]
            parent[rows[:, None], nodes[None, :]] = arg
    full = (1 << views) - 1
    last = best[full] + (arcs[:s, s] if p.closed else 0.0)
    u, mask, backwards = int(np.argmin(last)), full, []
    while u >= 0:
        backwards.append(u)
        previous = int(parent[mask, u])
        mask ^= 1 << int(p.node_view[u])
        u = previous if mask else -1
    return backwards[::-1]


def _best_choice(p: _Problem, order: Sequence[int]) -> list[int]:
    """The fastest configurations for the views in ``order``: dynamic programming (Viterbi)
    along the chain, ``best[j]`` the fastest route so far ending at the view's ``j``-th node."""
    s, arcs = p.nodes, p.arcs
    nodes = p.nodes_of[order[0]]
    best = arcs[s, nodes].copy()
    back = []
    for view in order[1:]:
        following = p.nodes_of[view]
        cand = best[:, None] + arcs[np.ix_(nodes, following)]  # (k_prev, k_next)
        arg = np.argmin(cand, axis=0)
        back.append(arg)
        best = cand[arg, np.arange(len(following))]
        nodes = following
    if p.closed:
        best = best + arcs[nodes, s]
    j = int(np.argmin(best))
    picks = [j]
    for arg in reversed(back):
        j = int(arg[j])
        picks.append(j)
    picks.reverse()
    return [int(p.nodes_of[view][j]) for view, j in zip(order, picks)]


def _routing(p: _Problem, *, time_limit_s: float, deterministic: bool) -> tuple[list[int], str]:
    """OR-Tools routing over the (view, solution) nodes with one disjunction per view."""
    from ortools.constraint_solver import pywrapcp

    from tpvp.path import routing_parameters

    s = p.nodes
    arcs = np.rint(p.arcs * _ROUTING_SCALE).astype(np.int64)
    if p.closed:
        size, end = s + 1, s
    else:  # a dummy end node reached from anywhere at zero cost gives an open path
        arcs = np.pad(arcs, ((0, 1), (0, 1)))
        size, end = s + 2, s + 1
    manager = pywrapcp.RoutingIndexManager(size, 1, [s], [end])
    routing = pywrapcp.RoutingModel(manager)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(arcs.tolist()))
    # Skipping a view saves at most its two arcs; a penalty above any route's cost never pays.
    penalty = int(arcs.max()) * (p.views + 2) + 1
    for nodes in p.nodes_of:
        routing.AddDisjunction([manager.NodeToIndex(int(u)) for u in nodes], penalty, 1)
    solution = routing.SolveWithParameters(routing_parameters(time_limit_s, deterministic))
    if solution is None and not deterministic:
        # On a loaded machine the clock can run out before the first solution.
        return _nearest_neighbour(p), "nearest_neighbour"
    if solution is None:
        raise SolverError("OR-Tools routing found no joint route")
    nodes, index = [], solution.Value(routing.NextVar(routing.Start(0)))
    while not routing.IsEnd(index):
        nodes.append(manager.IndexToNode(index))
        index = solution.Value(routing.NextVar(index))
    visited = sorted(int(p.node_view[u]) for u in nodes)
    if visited != list(range(p.views)):
        missing = sorted(set(range(p.views)) - set(visited))
        raise SolverError(f"OR-Tools routing returned a route that misses views {missing}")
    return nodes, "routing"


def _nearest_neighbour(p: _Problem) -> list[int]:
    """From the start always on to the nearest configuration of a view not yet visited (ties: the
    lowest node index)."""
    left = np.ones(p.nodes, dtype=bool)
    at, nodes = p.nodes, []
    for _ in range(p.views):
        u = int(np.argmin(np.where(left, p.arcs[at, :p.nodes], np.inf)))
        nodes.append(u)
        left[p.nodes_of[p.node_view[u]]] = False
        at = u
    return nodes

