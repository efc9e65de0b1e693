"""Global path (tpvp.path): Held-Karp against brute-force permutations, routing against exact."""

import itertools

import numpy as np
import pytest

from tpvp.metrics import movement_cost
from tpvp.path import PathConfig, cost_matrix, held_karp, route_through, shortest_path
from tpvp.viewspace import sphere


def _brute(c, start, return_to_start):
    others = [i for i in range(len(c)) if i != start]
    best = np.inf
    for perm in itertools.permutations(others):
        order = [start, *perm] + ([start] if return_to_start else [])
        best = min(best, sum(c[a, b] for a, b in zip(order[:-1], order[1:])))
    return best


def _cost(c, order):
    return sum(c[a, b] for a, b in zip(order[:-1], order[1:]))


def _sphere_points(rng, n, radius=0.4):
    p = rng.normal(size=(n, 3))
    return radius * p / np.linalg.norm(p, axis=1, keepdims=True)


@pytest.mark.parametrize("n", range(1, 9))
@pytest.mark.parametrize("return_to_start", [False, True])
def test_held_karp_matches_brute_force(n, return_to_start):
    rng = np.random.default_rng(n)
    c = rng.uniform(0.1, 1.0, size=(n, n))  # asymmetric on purpose
    np.fill_diagonal(c, 0.0)
    start = n // 2
    order = held_karp(c, start=start, return_to_start=return_to_start)
    assert order[0] == start
    assert sorted(set(order)) == list(range(n))
    assert len(order) == n + (1 if return_to_start else 0)
    assert _cost(c, order) == pytest.approx(_brute(c, start, return_to_start), abs=1e-12)


def test_shortest_path_reports_exact_method_and_cost():
    rng = np.random.default_rng(3)
    c = cost_matrix(_sphere_points(rng, 7))
    result = shortest_path(c, start=2)
    assert result.method == "held_karp" and result.optimal
    assert result.order[0] == 2
    assert result.cost == pytest.approx(_brute(c, 2, False), abs=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_routing_within_five_percent_of_exact(seed):
    rng = np.random.default_rng(10 + seed)
    c = cost_matrix(_sphere_points(rng, 13))
    exact = shortest_path(c, start=0)
    routed = shortest_path(c, start=0, exact_max_nodes=1, time_limit_s=0.3)
    assert routed.method == "routing" and not routed.optimal
    assert sorted(routed.order) == list(range(13)) and routed.order[0] == 0
    assert exact.cost <= routed.cost + 1e-9
    assert routed.cost <= 1.05 * exact.cost


def test_routing_closed_tour_returns_to_start():
    rng = np.random.default_rng(5)
    c = cost_matrix(_sphere_points(rng, 10))
    routed = shortest_path(c, start=4, return_to_start=True, exact_max_nodes=1, time_limit_s=0.2)
    exact = shortest_path(c, start=4, return_to_start=True)
    assert routed.order[0] == routed.order[-1] == 4 and len(routed.order) == 11
    assert routed.cost <= 1.05 * exact.cost


def test_euclidean_cost_matrix_matches_loop():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(6, 3))
    c = cost_matrix(p)
    naive = np.array([[np.linalg.norm(a - b) for b in p] for a in p])
    np.testing.assert_allclose(c, naive, atol=1e-12)


def test_callable_metric():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]])
    c = cost_matrix(p, metric=lambda a, b: float(np.abs(a - b).sum()))
    assert c[0, 2] == 2.0 and c[2, 0] == 2.0 and c[1, 1] == 0.0


def test_single_node():
    result = shortest_path(np.zeros((1, 1)))
    assert result.order == (0,) and result.cost == 0.0


@pytest.mark.parametrize(
    "costs, kwargs",
    [(np.zeros((2, 3)), {}), (np.zeros((0, 0)), {}), (-np.ones((2, 2)), {}),
     (np.full((2, 2), np.nan), {}), (np.zeros((2, 2)), {"start": 2})],
)
def test_bad_input_raises_value_error(costs, kwargs):
    with pytest.raises(ValueError):
        shortest_path(costs, **kwargs)


def test_bad_metric_raises_value_error():
    with pytest.raises(ValueError):
        cost_matrix(np.zeros((2, 3)), metric="manhattan")


def _nearest_neighbour(c: np.ndarray, start: int) -> list[int]:
    """Naive reference: from ``start`` always to the cheapest unvisited node (an open path)."""
    order, left = [start], set(range(len(c))) - {start}
    while left:
        nxt = min(left, key=lambda j: (c[order[-1], j], j))
        order.append(nxt)
        left.remove(nxt)
    return order


def _nearest_neighbour_cost(c: np.ndarray, start: int) -> float:
    order = _nearest_neighbour(c, start)
    return float(sum(c[a, b] for a, b in zip(order, order[1:])))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_deterministic_routing_repeats_and_descends_from_the_nearest_neighbour_path(seed):
    pts = np.random.default_rng(seed).uniform(-0.4, 0.4, size=(40, 3))
    c = cost_matrix(pts)
    runs = [shortest_path(c, start=3, exact_max_nodes=15, deterministic=True) for _ in range(3)]
    assert runs[0].method == "routing"
    assert runs[0].order == runs[1].order == runs[2].order
    assert runs[0].order[0] == 3 and sorted(runs[0].order) == list(range(40))
    assert runs[0].cost <= _nearest_neighbour_cost(c, 3) + 1e-4  # arcs are rounded to micrometres
    assert runs[0].cost == pytest.approx(sum(c[a, b] for a, b in zip(runs[0].order, runs[0].order[1:])))


def test_routing_without_a_first_solution_in_time_falls_back_to_the_nearest_neighbour_path():
    # 400 nodes: OR-Tools cannot build its first path (160k arc evaluations) within 1 ms
    pts = np.random.default_rng(4).uniform(-0.4, 0.4, size=(400, 3))
    c = cost_matrix(pts)
    result = shortest_path(c, start=7, time_limit_s=0.001)
    assert list(result.order) == _nearest_neighbour(c, 7)
    assert result.method == "routing" and not result.optimal


def test_route_with_a_free_start_is_the_best_open_path_over_named_positions():
    from tpvp.path import PathConfig, route

    rng = np.random.default_rng(3)
    pts = _sphere_points(rng, 6)
    ids = [f"v{i}" for i in range(6)]
    result = route(pts, ids, config=PathConfig(metric="euclidean"))
    c = cost_matrix(pts)
    best = min(_cost(c, list(p)) for p in itertools.permutations(range(6)))
    assert result.cost == pytest.approx(best, abs=1e-12)
    assert sorted(result.nodes) == list(range(6)) and result.order == tuple(ids[i] for i in result.nodes)
    assert [(leg.source, leg.target) for leg in result.legs] == list(zip(result.order, result.order[1:]))
    assert result.cost == pytest.approx(sum(leg.cost for leg in result.legs), abs=1e-15)


def test_route_from_a_start_returns_to_it_with_the_return_leg():
    from tpvp.path import PathConfig, route

    rng = np.random.default_rng(4)
    pts = _sphere_points(rng, 6)
    ids = [f"v{i}" for i in range(6)]
    closed = route(pts, ids, start=2, config=PathConfig(metric="euclidean", return_to_start=True))
    c = cost_matrix(pts)
    assert closed.order[0] == closed.order[-1] == "v2" and len(closed.legs) == 6
    assert closed.legs[-1].target == "v2" and closed.legs[-1].cost == pytest.approx(c[closed.nodes[-2], 2], abs=0)
    assert closed.cost == pytest.approx(_brute(c, 2, True), abs=1e-12)
    assert route(pts[:1], ids[:1], start=0, config=PathConfig(return_to_start=True)).legs == ()


def test_route_views_refuses_repeated_ids_an_unknown_start_and_too_many_views():
    from tpvp.errors import InputError
    from tpvp.path import route_views

    pts = _sphere_points(np.random.default_rng(5), 3)
    for kwargs, code in (({"ids": ["a", "a", "b"]}, "invalid_views"), ({"start": "z"}, "invalid_views"),
                         ({"max_views": 2}, "too_many_views")):
        args = {"ids": ["a", "b", "c"], **kwargs}
        with pytest.raises(InputError) as info:
            route_views(args.pop("ids"), pts, **args)
        assert info.value.code == code


def test_route_through_without_start_is_the_best_open_path():
    space = sphere(26)
    views = [space[i] for i in (0, 5, 9, 14, 20)]
    path, ordered = route_through(views)
    best = min(movement_cost(np.array([v.position for v in perm])) for perm in itertools.permutations(views))
    assert path.cost == pytest.approx(best, rel=1e-9)
    assert sorted(path.nodes) == [0, 1, 2, 3, 4] and path.order == tuple(v.id for v in ordered)
    assert movement_cost(np.array([v.position for v in ordered])) == pytest.approx(best, rel=1e-9)


def test_route_through_from_a_start_leaves_the_start_out_of_the_order():
    space = sphere(26)
    views = [space[i] for i in (5, 9, 14)]
    path, ordered = route_through(views, start=space[0], config=PathConfig(return_to_start=True))
    assert path.order[0] == path.order[-1] == space.ids[0] and len(path.legs) == len(views) + 1
    assert sorted(v.id for v in ordered) == sorted(v.id for v in views) and list(path.order[1:-1]) == [
        v.id for v in ordered]
