"""Global path: the shortest tour from the current view through the chosen views (paper Sec. III).

The released code fixes node 0 to the current view, leaves the end free (an open Hamiltonian
path) and uses the movement metric as edge cost. Here:

* up to ``exact_max_nodes`` nodes (start included) the path is exact, by Held-Karp dynamic
  programming vectorised with numpy over the subsets of one size at a time (O(2^n n^2) time,
  O(2^n n) memory; 15 nodes take a few milliseconds);
* beyond, OR-Tools routing (cheapest-arc start, guided local search) within a time limit, with a
  dummy end node at zero cost for an open path.

Edge costs come from :func:`cost_matrix`: ``"euclidean"`` (straight segment) or ``"sphere"`` (the
segment, or secant + arc + secant when it cuts the sphere around the plant; docs/method.md#the-simulator-behind-the-published-numbers), through
:func:`tpvp.metrics.segment_cost`, or any callable ``cost(a, b) -> float``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Callable, Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tpvp.bounds import MAX_MAGNITUDE, REQUEST_TIME_LIMIT
from tpvp.errors import SolverError

if TYPE_CHECKING:  # view spaces import nothing of the path; the path needs only their positions and ids
    from tpvp.viewspace import View

__all__ = ["Leg", "PathConfig", "PathResult", "Route", "check_route_request", "cost_matrix", "held_karp", "route",
           "routing_parameters",
           "route_through", "route_views", "shortest_path"]

Metric = Literal["euclidean", "sphere"]

#: Routing needs integer arc costs: metres are scaled to micrometres.
_ROUTING_SCALE = 1_000_000


class PathConfig(BaseModel):
    """Options of the global path stage."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    metric: Metric = Field(
        "sphere",
        description="Edge cost: 'euclidean' segment, or 'sphere' detour around the plant "
        "(secant + arc + secant when the segment cuts the sphere of radius object size * sqrt 2; "
        "docs/method.md#the-simulator-behind-the-published-numbers, the released code's metric).",
    )
    return_to_start: bool = Field(
        False, description="Close the tour at the start view (released code: open end)."
    )
    exact_max_nodes: int = Field(
        15, ge=1, le=20, description="Largest node count (start included) solved by Held-Karp."
    )
    time_limit_s: Annotated[float, REQUEST_TIME_LIMIT] = Field(
        0.2, gt=0, le=MAX_MAGNITUDE, description="OR-Tools routing time limit beyond exact_max_nodes (seconds); "
        "guided local search always runs to it (0.2 s is within a few % of 1 s on 16-63 views)."
    )
    deterministic: bool = Field(
        False, description="Beyond exact_max_nodes, descend greedily from the cheapest-arc path to "
        "a local minimum instead of running guided local search against the clock: the same input "
        "gives the same path under any machine load (usually a slightly longer one)."
    )
    sphere_radius: float = Field(
        0.12 * 2**0.5,
        gt=0,
        le=MAX_MAGNITUDE,
        description="Radius r of the sphere the 'sphere' metric detours around, metres "
        "(object size 0.12 m * sqrt 2).",
    )


@dataclass(frozen=True)
class PathResult:
    """An ordered path over the nodes of a cost matrix.

    Attributes:
        order: Node indices in visiting order, starting with the start node (and ending with it
            again when the tour returns to the start).
        cost: Sum of the edge costs along ``order`` (metres for the movement metrics).
        method: ``"trivial"`` (one node), ``"held_karp"`` or ``"routing"``.
        optimal: True when the order is proven shortest (Held-Karp, trivial).
        seconds: Wall-clock time of the solve.
    """

    order: tuple[int, ...]
    cost: float
    method: str
    optimal: bool
    seconds: float


@dataclass(frozen=True)
class Leg:
    """One move of a path: from view ``source`` to view ``target`` at ``cost`` (metres for the
    movement metrics)."""

    source: str
    target: str
    cost: float


@dataclass(frozen=True)
class Route:
    """A path over named positions (:func:`route`).

    Attributes:
        nodes: Indices into the positions in visiting order (the start again at the end of a
            closed tour).
        order: The ids of ``nodes``.
        legs: The moves between consecutive nodes, ``len(order) - 1`` of them.
        cost: Sum of the legs' costs.
        metric: The movement metric of the costs.
        method: ``"trivial"`` (at most one node), ``"held_karp"`` or ``"routing"``.
        optimal: True when the order is proven shortest.
        seconds: Wall-clock time of the solve.
    """

    nodes: tuple[int, ...]
    order: tuple[str, ...]
    legs: tuple[Leg, ...]
    cost: float
    metric: str
    method: str
    optimal: bool
    seconds: float

    def summary(self) -> dict:
        """Plain, JSON-ready data: ``order``, ``legs`` (``source``, ``target``, ``cost``),
        ``total_cost``, ``metric``, ``method``, ``optimal``."""
        return {"order": list(self.order), "legs": [vars(leg).copy() for leg in self.legs],
                "total_cost": self.cost, "metric": self.metric, "method": self.method, "optimal": self.optimal}


def route(
    positions: np.ndarray,
    ids: Sequence[str],
    *,
    start: int | None = None,
    config: PathConfig | None = None,
    center: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0),
    plant_scale: float = 1.0,
) -> Route:
    """Shortest path through every one of ``positions (V, 3)`` metres, named by ``ids``.

    With ``start`` (an index into ``positions``) the path begins there and, with
    ``config.return_to_start``, returns to it; without, the start is free: a virtual node at zero
    cost to every position goes in front (and counts towards ``exact_max_nodes``), so the path
    begins wherever it is shortest. The 'sphere' metric detours around a sphere at ``center`` of
    radius ``config.sphere_radius`` x ``plant_scale``. A single position (or none) has no legs.
    """
    config = config or PathConfig()
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    ids = [str(i) for i in ids]
    if len(ids) != len(pts):
        raise ValueError(f"ids must name every position: {len(ids)} ids for {len(pts)} positions")
    if start is not None and not 0 <= int(start) < len(pts):
        raise ValueError(f"start must index a position in [0, {len(pts)}), got {start!r}")
    if len(pts) <= 1:
        return Route(tuple(range(len(pts))), tuple(ids), (), 0.0, config.metric, "trivial", True, 0.0)
    costs = cost_matrix(pts, metric=config.metric, center=center, radius=config.sphere_radius * plant_scale)
    options = {"exact_max_nodes": config.exact_max_nodes, "time_limit_s": config.time_limit_s,
               "deterministic": config.deterministic}
    if start is None:
        result = shortest_path(np.pad(costs, ((1, 0), (1, 0))), start=0, **options)
        nodes = tuple(i - 1 for i in result.order[1:])
    else:
        result = shortest_path(costs, start=int(start), return_to_start=config.return_to_start, **options)
        nodes = tuple(result.order)
    legs = tuple(Leg(ids[a], ids[b], float(costs[a, b])) for a, b in zip(nodes, nodes[1:]))
    return Route(nodes, tuple(ids[i] for i in nodes), legs, float(sum(leg.cost for leg in legs)), config.metric,
                 result.method, bool(result.optimal), result.seconds)


def route_through(views: Sequence[View], *, start: View | None = None, config: PathConfig | None = None,
                  center: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0),
                  plant_scale: float = 1.0) -> tuple[Route, tuple[View, ...]]:
    """The shortest path from ``start`` through ``views`` (:func:`route` over
    ``[start] + views``; without ``start`` it begins wherever it is shortest), and ``views`` in
    its order, ``start`` left out. ``center`` and ``plant_scale`` are the 'sphere' metric's, as
    
    :func:`route` takes them."""
    nodes = ([] if start is None else [start]) + list(views)
    first = 0 if start is None else 1
    path = route(np.array([v.position for v in nodes]).reshape(-1, 3), [v.id for v in nodes],
                 start=None if start is None else 0, config=config, center=center, plant_scale=plant_scale)
    return path, tuple(nodes[i] for i in path.nodes if i >= first)


def check_route_request(ids: Sequence[str], start: str | None = None, max_views: int | None = None) -> None:
    """The checks of :func:`route_views` on their own (a server runs them before queueing the work).

    Raises:
        InputError: ``too_many_views`` beyond ``max_views`` (default :data:`tpvp.limits.MAX_VIEWS`),
            or ``invalid_views`` for repeated ids or a ``start`` that is not one of them.
    """
    from tpvp.limits import MAX_VIEWS, check_view_count
    from tpvp.viewspace import check_view_ids

    check_view_count(len(ids), MAX_VIEWS if max_views is None else max_views)
    check_view_ids(list(ids), start)


def route_views(ids: Sequence[str], positions: np.ndarray, *, start: str | None = None,
                metric: Metric = "euclidean", center: Sequence[float] = (0.0, 0.0, 0.0),
                radius: float | None = None, max_views: int | None = None) -> Route:
    """:func:`route` as a request names it: views by ``ids`` at ``positions (V, 3)`` metres, the
    start by id (free when None), the sphere ``radius`` (default :class:`PathConfig`'s) around
    ``center``. Raises as :func:`check_route_request` does.
    """
    ids = [str(i) for i in ids]
    check_route_request(ids, start, max_views)
    update = {"metric": metric} if radius is None else {"metric": metric, "sphere_radius": float(radius)}
    return route(positions, ids, start=None if start is None else ids.index(start),
                 config=PathConfig(**update), center=center)


def cost_matrix(
    positions: np.ndarray,
    *,
    metric: Metric | Callable[[np.ndarray, np.ndarray], float] = "euclidean",
    center: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    radius: float = 0.12 * 2**0.5,
) -> np.ndarray:
    """Pairwise movement costs between view positions.

    Args:
        positions: (N, 3) view positions, metres.
        metric: ``"euclidean"``, ``"sphere"`` (via :func:`tpvp.metrics.segment_cost`) or a
            callable ``cost(a, b)`` of two (3,) positions.
        center: (3,) centre of the detour sphere, metres (``"sphere"`` only).
        radius: Detour sphere radius, metres (``"sphere"`` only).

    Returns:
        (N, N) float64 matrix with a zero diagonal.
    """
    pts = np.asarray(positions, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("positions must be finite")
    if metric == "euclidean":
        return np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    if metric == "sphere":
        from tpvp.metrics import segment_cost

        def fn(a, b):
            return segment_cost(a, b, metric="sphere", center=center, radius=radius)
    elif callable(metric):
        fn = metric
    else:
        raise ValueError(f"metric must be 'euclidean', 'sphere' or a callable, got {metric!r}")
    n = len(pts)
    out = np.zeros((n, n), dtype=np.float64)
    for i in range(n):
        for j in range(i + 1, n):
            out[i, j] = out[j, i] = float(fn(pts[i], pts[j]))
    return out


def shortest_path(
    costs: np.ndarray,
    *,
    start: int = 0,
    return_to_start: bool = False,
    exact_max_nodes: int = 15,
    time_limit_s: float = 0.2,
    deterministic: bool = False,
) -> PathResult:
    """Shortest Hamiltonian path over all nodes from ``start`` (open end, or a closed tour).

    Args:
        costs: (N, N) non-negative edge costs (asymmetric allowed), e.g. from :func:`cost_matrix`.
        start: Index of the fixed first node (the robot's current view).
        return_to_start: Close the tour at ``start``.
        exact_max_nodes: Held-Karp up to this many nodes, OR-Tools routing beyond.
        time_limit_s: Routing time limit in seconds.
        deterministic: Routing by greedy descent to a local minimum (no clock), see
            :class:`PathConfig`.

    Returns:
        A :class:`PathResult`.

    Raises:
        ValueError: On a non-square, negative or non-finite matrix or a bad start index.
        SolverError: When routing finds no solution.
    """
    t0 = time.perf_counter()
    c = _check_costs(costs)
    n = len(c)
    if not 0 <= int(start) < n:
        raise ValueError(f"start must index a node in [0, {n}), got {start!r}")
    start = int(start)
    if n == 1:
        return PathResult((start, start) if return_to_start else (start,), 0.0, "trivial", True,
                          time.perf_counter() - t0)
    if n <= exact_max_nodes:
        order = held_karp(c, start=start, return_to_start=return_to_start)
        method, optimal = "held_karp", True
    else:
        order = _routing(c, start=start, return_to_start=return_to_start, time_limit_s=time_limit_s,
                         deterministic=deterministic)
        method, optimal = "routing", False
    return PathResult(tuple(order), _path_cost(c, order), method, optimal, time.perf_counter() - t0)


def held_karp(costs: np.ndarray, *, start: int = 0, return_to_start: bool = False) -> list[int]:
    """Exact shortest Hamiltonian path from ``start`` by Held-Karp dynamic programming.

    ``dp[S, k]`` is the cheapest path from the start through the node set ``S`` (a bit mask over
    the other nodes) ending at ``k`` in ``S``; all masks of one popcount are relaxed at once.

    Args:
        costs: (N, N) edge costs, N <= 20.
        start: Fixed first node.
        return_to_start: Add the edge back to ``start`` to the objective and the order.

    Returns:
        Node order starting with ``start`` (and ending with it when ``return_to_start``).
    """
    c = _check_costs(costs)
    n_all = len(c)
    if n_all > 20:
        raise ValueError(f"held_karp handles at most 20 nodes, got {n_all}")
    others = np.array([i for i in range(n_all) if i != start], dtype=np.int64)
    m = len(others)
    if m == 0:
        return [start, start] if return_to_start else [start]
    inner = c[np.ix_(others, others)]  # (m, m)
    first = c[start, others]  # (m,)
    full = (1 << m) - 1
    dp = np.full((1 << m, m), np.inf)
    parent = np.full((1 << m, m), -1, dtype=np.int8)
    bits = 1 << np.arange(m)
    dp[bits, np.arange(m)] = first
    popcount = np.array([bin(s).count("1") for s in range(1 << m)])
    for size in range(2, m + 1):
        masks = np.flatnonzero(popcount == size)  # (q,)
        member = (masks[:, None] & bits[None, :]) != 0  # (q, m): k in S
        for k in range(m):  # vectorised over the masks; loop over the end node only
            rows = masks[member[:, k]]
            prev = rows ^ bits[k]
            cand = dp[prev] + inner[:, k][None, :]  # (q_k, m) over the previous end j
            best = np.argmin(cand, axis=1)
            dp[rows, k] = cand[np.arange(len(rows)), best]
            parent[rows, k] = best
    final = dp[full] + (c[others, start] if return_to_start else 0.0)
    k = int(np.argmin(final))
    order, mask = [], full
    while k >= 0:
        order.append(k)
        prev_k = int(parent[mask, k])
        mask ^= 1 << k
        k = prev_k if mask else -1
    path = [start] + [int(others[k]) for k in reversed(order)]
    return path + [start] if return_to_start else path


def _routing(c: np.ndarray, *, start: int, return_to_start: bool, time_limit_s: float,
             deterministic: bool = False) -> list[int]:
    from ortools.constraint_solver import pywrapcp

    n = len(c)
    arcs = np.rint(c * _ROUTING_SCALE).astype(np.int64)
    if return_to_start:
        size, end = n, start
    else:  # a dummy end node reached from anywhere at zero cost gives an open path
        arcs = np.pad(arcs, ((0, 1), (0, 1)))
        size, end = n + 1, n
    manager = pywrapcp.RoutingIndexManager(size, 1, [start], [end])
    routing = pywrapcp.RoutingModel(manager)
    table = arcs.tolist()

    def arc(i, j):
        return table[manager.IndexToNode(i)][manager.IndexToNode(j)]

    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitCallback(arc))
    solution = routing.SolveWithParameters(routing_parameters(time_limit_s, deterministic))
    if solution is None and not deterministic:
        # On a loaded machine (or with hundreds of nodes) the clock can run out before the first
        # solution: fall back to the nearest-neighbour path, which never fails.
        return _nearest_neighbour(c, start=start, return_to_start=return_to_start)
    if solution is None:
        raise SolverError("OR-Tools routing found no path")
    order, index = [], routing.Start(0)
    while not routing.IsEnd(index):
        order.append(manager.IndexToNode(index))
        index = solution.Value(routing.NextVar(index))
    return order + [start] if return_to_start else order


def routing_parameters(time_limit_s: float, deterministic: bool):
    """OR-Tools routing's search parameters of the paths and the arm's routes: a cheapest-arc first
    solution, then guided local search to ``time_limit_s``, or with ``deterministic`` a greedy
    descent to a local minimum with no clock (a 30 s safety net only: it ends by itself long
    before it on plan-sized problems)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    if deterministic:
        params.local_search_metaheuristic = metaheuristic.GREEDY_DESCENT
        params.time_limit.FromSeconds(max(30, int(time_limit_s)))
    else:
        params.local_search_metaheuristic = metaheuristic.GUIDED_LOCAL_SEARCH
        params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    return params


def _nearest_neighbour(c: np.ndarray, *, start: int, return_to_start: bool) -> list[int]:
    """From ``start`` always on to the cheapest unvisited node (ties: the lowest index)."""
    order, left = [start], np.ones(len(c), dtype=bool)
    left[start] = False
    for _ in range(len(c) - 1):
        row = np.where(left, c[order[-1]], np.inf)
        order.append(int(np.argmin(row)))
        left[order[-1]] = False
    return order + [start] if return_to_start else order


def _check_costs(costs: np.ndarray) -> np.ndarray:
    c = np.asarray(costs, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] == 0:
        raise ValueError(f"costs must be a non-empty square (N, N) matrix, got {c.shape}")
    if not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ValueError("costs must be finite and >= 0")
    return c


def _path_cost(c: np.ndarray, order) -> float:
    idx = np.asarray(order, dtype=np.int64)
    return float(c[idx[:-1], idx[1:]].sum()) if len(idx) > 1 else 0.0
