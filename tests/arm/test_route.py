"""The joint-space route (a generalised TSP) against brute force over orders and choices."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from tpvp.arm.route import START, fixed_order_route, joint_route
from tpvp.arm.timing import JointLimits, move_time, move_times
from tpvp.errors import SolverError


def _instance(views: int, solutions, n: int, seed: int):
    """Random limits, ``views`` configuration arrays (``solutions`` rows each, or a list of
    counts) and a start, all within the limits."""
    rng = np.random.default_rng(seed)
    limits = JointLimits(-np.pi * np.ones(n), np.pi * np.ones(n), rng.uniform(0.5, 2.0, n), rng.uniform(1.0, 5.0, n))
    counts = [solutions] * views if np.isscalar(solutions) else list(solutions)
    configs = [rng.uniform(-np.pi, np.pi, (k, n)) for k in counts]
    return limits, configs, rng.uniform(-np.pi, np.pi, n)


def _route_time(configs, visits, limits, start, closed=False, cost=None) -> float:
    """Time of visiting ``visits`` [(view, solution)] from ``start`` (None: begin at the first)."""
    cost = cost or (lambda a, b: move_time(a, b, limits))
    q = [configs[v][s] for v, s in visits]
    t = sum(cost(a, b) for a, b in itertools.pairwise(q))
    if start is not None:
        t += cost(start, q[0]) + (cost(q[-1], start) if closed else 0.0)
    return float(t)


def _brute_force(configs, limits, start, closed=False, orders=None):
    """Naive reference: the fastest time over every order (or the given ones) and every choice,
    from scalar move times."""
    visits = [(v, j) for v in range(len(configs)) for j in range(len(configs[v]))]
    q = [configs[v][j] for v, j in visits]
    arcs = np.array([[move_time(a, b, limits) for b in q] for a in q])
    first = np.array([move_time(start, b, limits) if start is not None else 0.0 for b in q])
    back = np.array([move_time(a, start, limits) if closed else 0.0 for a in q])
    node = {visit: i for i, visit in enumerate(visits)}
    best = np.inf
    for order in orders or itertools.permutations(range(len(configs))):
        paths = np.array([[node[v, j] for v, j in zip(order, choice)]
                          for choice in itertools.product(*(range(len(configs[v])) for v in order))])
        t = first[paths[:, 0]] + back[paths[:, -1]] + arcs[paths[:, :-1], paths[:, 1:]].sum(axis=1)
        best = min(best, float(t.min()))
    return best


def _check_consistent(route, configs, limits, start, closed=False):
    assert sorted(route.order) == list(range(len(configs)))
    np.testing.assert_array_equal(route.configurations,
                                  [configs[v][s] for v, s in zip(route.order, route.choice)])
    legs = [move_time(start, route.configurations[0], limits) if start is not None else 0.0]
    legs += [move_time(a, b, limits) for a, b in zip(route.configurations, route.configurations[1:])]
    np.testing.assert_allclose(route.leg_seconds, legs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(route.arrival, np.cumsum(legs), rtol=1e-12, atol=1e-12)
    back = move_time(route.configurations[-1], start, limits) if closed else 0.0
    assert route.return_seconds == pytest.approx(back, rel=1e-12, abs=1e-12)
    assert route.total_seconds == pytest.approx(sum(legs) + back, rel=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_exact_equals_brute_force_on_small_instances(seed):
    n = 2 + seed % 5
    counts = [3, 3, 1, 2, 3] if seed % 2 else 3
    limits, configs, start = _instance(5, counts, n, seed)
    for s, closed in ((None, False), (start, False), (start, True)):
        route = joint_route(configs, limits, start=s, return_to_start=closed)
        assert route.method == "exact" and route.optimal
        _check_consistent(route, configs, limits, s, closed)
        assert route.total_seconds == pytest.approx(_brute_force(configs, limits, s, closed), rel=1e-12)


@pytest.mark.parametrize("views,seed", [(7, 0), (8, 1), (8, 2)])
def test_routing_is_within_two_percent_of_exact(views, seed):
    limits, configs, start = _instance(views, 4, 6, 100 + seed)
    exact = joint_route(configs, limits, start=start)
    routed = joint_route(configs, limits, start=start, exact_max_views=0, time_limit_s=0.3)
    assert exact.method == "exact" and routed.method == "routing" and not routed.optimal
    _check_consistent(routed, configs, limits, start)
    assert exact.total_seconds <= routed.total_seconds + 1e-9
    assert routed.total_seconds <= 1.02 * exact.total_seconds
    free = joint_route(configs, limits, exact_max_views=0, time_limit_s=0.3)  # a virtual start
    assert free.leg_seconds[0] == 0.0
    assert free.total_seconds <= 1.02 * joint_route(configs, limits).total_seconds


def test_deterministic_routing_repeats_itself_and_visits_every_view():
    limits, configs, start = _instance(14, 3, 4, 9)
    first = joint_route(configs, limits, start=start, deterministic=True, return_to_start=True)
    second = joint_route(configs, limits, start=start, deterministic=True, return_to_start=True)
    assert first.method == "routing"
    assert (first.order, first.choice) == (second.order, second.choice)
    _check_consistent(first, configs, limits, start, closed=True)


def test_fixed_order_chooses_the_fastest_configurations():
    rng = np.random.default_rng(11)
    for seed in range(5):
        limits, configs, start = _instance(5, [3, 1, 4, 2, 3], 3, 200 + seed)
        order = [int(v) for v in rng.permutation(5)]
        for s, closed in ((None, False), (start, False), (start, True)):
            route = fixed_order_route(configs, order, limits, start=s, return_to_start=closed)
            assert list(route.order) == order and route.method == "fixed_order"
            _check_consistent(route, configs, limits, s, closed)
            assert route.total_seconds == pytest.approx(_brute_force(configs, limits, s, closed, [order]), rel=1e-12)


def test_the_route_is_never_slower_than_any_fixed_order():
    rng = np.random.default_rng(12)
    for views, seed in ((6, 0), (12, 1)):  # exact, then routing
        limits, configs, start = _instance(views, 3, 4, 300 + seed)
        route = joint_route(configs, limits, start=start, time_limit_s=0.3)
        orders = [list(range(views)), list(route.order)] + [[int(v) for v in rng.permutation(views)] for _ in range(20)]
        fastest = min(fixed_order_route(configs, o, limits, start=start).total_seconds for o in orders)
        assert route.total_seconds <= fastest + 1e-9


def test_single_solution_views_single_view_and_no_view():
    limits, configs, start = _instance(4, 1, 3, 13)
    route = joint_route(configs, limits, start=start)
    assert route.choice == (0, 0, 0, 0)
    assert route.total_seconds == pytest.approx(_brute_force(configs, limits, start))
    one = joint_route(configs[:1] + [], limits, start=start)
    assert one.method == "trivial" and one.order == (0,)
    limits, configs, start = _instance(1, 5, 3, 14)
    one = joint_route(configs, limits, start=start, return_to_start=True)
    best = min(range(5), key=lambda j: 2 * move_time(start, configs[0][j], limits))  # symmetric there and back
    assert one.choice == (best,) and one.total_seconds == pytest.approx(2 * move_time(start, configs[0][best], limits))
    none = joint_route([], limits, start=start)
    assert none.order == () and none.total_seconds == 0.0 and none.configurations.shape == (0, 3)


def test_costs_and_pair_cost_overrides():
    limits, configs, start = _instance(5, 2, 3, 15)

    def euclid(a, b):
        return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)

    route = joint_route(configs, limits, start=start, costs=euclid)
    cost = lambda a, b: float(np.linalg.norm(a - b))
    best = min(_route_time(configs, list(zip(o, c)), limits, start, cost=cost)
               for o in itertools.permutations(range(5)) for c in itertools.product(range(2), repeat=5))
    assert route.total_seconds == pytest.approx(best, rel=1e-12)
    # a free arc from the start into view 3, solution 1, and on into view 0, solution 0
    cheap = {(START, 0, 3, 1): 0.0, (3, 1, 0, 0): 0.0}
    route = joint_route(configs, limits, start=start, pair_cost=cheap)
    assert route.order[:2] == (3, 0) and route.choice[:2] == (1, 0)
    assert route.leg_seconds[:2].tolist() == [0.0, 0.0]
    fixed = fixed_order_route(configs, route.order, limits, start=start, pair_cost=cheap)
    assert fixed.total_seconds == pytest.approx(route.total_seconds)


def test_routing_falls_back_to_nearest_neighbour(monkeypatch):
    from ortools.constraint_solver import pywrapcp

    limits, configs, start = _instance(12, 2, 3, 16)
    monkeypatch.setattr(pywrapcp.RoutingModel, "SolveWithParameters", lambda self, params: None)
    route = joint_route(configs, limits, start=start, time_limit_s=0.1)
    assert route.method == "nearest_neighbour"
    _check_consistent(route, configs, limits, start)
    with pytest.raises(SolverError, match="no joint route"):
        joint_route(configs, limits, start=start, deterministic=True)


def test_summary_is_json_ready():
    limits, configs, start = _instance(3, 2, 2, 17)
    data = json.loads(json.dumps(joint_route(configs, limits, start=start).summary()))
    assert set(data) >= {"order", "choice", "configurations", "arrival", "leg_seconds", "total_seconds", "method",
                         "optimal", "seconds"}
    assert len(data["configurations"]) == 3 and data["method"] == "exact"


def test_bad_inputs_name_the_argument():
    limits, configs, start = _instance(3, 2, 3, 18)
    with pytest.raises(ValueError, match=r"configs\[1\] is empty"):
        joint_route([configs[0], np.zeros((0, 3)), configs[2]], limits)
    with pytest.raises(ValueError, match=r"configs\[2\] must have shape \(k, 3\)"):
        joint_route([configs[0], configs[1], np.zeros((2, 4))], limits)
    bad = [c.copy() for c in configs]
    bad[0][1, 2] = np.nan
    with pytest.raises(ValueError, match=r"configs\[0\] must be finite"):
        joint_route(bad, limits)
    bad[0][1, 2] = 4.0
    with pytest.raises(ValueError, match=r"configs\[0\]\[1\] lies outside the joint limits"):
        joint_route(bad, limits)
    with pytest.raises(ValueError, match=r"start must have shape \(3,\)"):
        joint_route(configs, limits, start=np.zeros(2))
    with pytest.raises(ValueError, match="return_to_start needs a start"):
        joint_route(configs, limits, return_to_start=True)
    with pytest.raises(ValueError, match="pair_cost names no configuration"):
        joint_route(configs, limits, pair_cost={(0, 5, 1, 0): 1.0})
    with pytest.raises(ValueError, match="pair_cost names the start"):
        joint_route(configs, limits, pair_cost={(START, 0, 1, 0): 1.0})
    with pytest.raises(ValueError, match="must be finite seconds"):
        joint_route(configs, limits, start=start, pair_cost={(START, 0, 1, 0): -1.0})
    with pytest.raises(ValueError, match="order must be a permutation"):
        fixed_order_route(configs, [0, 0, 1], limits)
    with pytest.raises(ValueError, match=r"costs\(configs, configs\) must return shape"):
        joint_route(configs, limits, costs=lambda a, b: np.zeros((len(a), 1)))
    with pytest.raises(ValueError, match="time_limit_s"):
        joint_route(configs, limits, time_limit_s=0)
    # the default costs are the vectorised move times
    q = np.concatenate(configs)
    np.testing.assert_allclose(move_times(q, q, limits)[0, 3], move_time(q[0], q[3], limits))
