"""Set cover (tpvp.setcover) against brute force on small seeded instances."""

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

from tpvp.errors import PlanningError
from tpvp.setcover import greedy_cover, solve_set_cover


def _random_instance(seed, n_views=8, n_voxels=40, density=0.3):
    rng = np.random.default_rng(seed)
    matrix = rng.random((n_views, n_voxels)) < density
    matrix[:, :3] = False  # three voxels no view sees
    return matrix


def _brute_min_cost(matrix, costs, target, allowed, visited):
    """Cheapest subset of the allowed views reaching ``target`` of the coverable voxels."""
    seen_visited = matrix[visited].any(axis=0) if visited else np.zeros(matrix.shape[1], bool)
    coverable = seen_visited | matrix[allowed].any(axis=0)
    need = int(np.ceil(target * coverable.sum() - 1e-9))
    best = np.inf
    for r in range(len(allowed) + 1):
        for subset in itertools.combinations(allowed, r):
            covered = seen_visited | (matrix[list(subset)].any(axis=0) if subset else False)
            if covered.sum() >= need:
                best = min(best, sum(costs[v] for v in subset))
    return best


def _brute_max_coverage(matrix, allowed, budget):
    best = 0
    for r in range(budget + 1):
        for subset in itertools.combinations(allowed, r):
            if subset:
                best = max(best, int(matrix[list(subset)].any(axis=0).sum()))
    return best


@pytest.mark.parametrize("seed", range(12))
def test_unit_cost_cover_matches_brute_force(seed):
    matrix = _random_instance(seed)
    result = solve_set_cover(sp.csr_matrix(matrix), num_workers=2, time_limit_s=20)
    best = _brute_min_cost(matrix, np.ones(8), 1.0, list(range(8)), [])
    assert result.status == "optimal"
    assert result.objective == best == len(result.views)
    assert result.bound == best
    assert matrix[list(result.views)].any(axis=0).sum() == matrix.any(axis=0).sum()
    assert result.covered_fraction == 1.0
    assert result.uncoverable == int((~matrix.any(axis=0)).sum())


@pytest.mark.parametrize("seed", range(8))
def test_weighted_cover_with_visited_and_forbidden_matches_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    matrix = _random_instance(100 + seed, n_views=9)
    costs = rng.uniform(0.5, 3.0, size=9)
    visited, forbidden = [0], [1, 2]
    allowed = [v for v in range(9) if v not in visited + forbidden]
    result = solve_set_cover(matrix, visited=visited, forbidden=forbidden, costs=costs,
                             num_workers=2)
    best = _brute_min_cost(matrix, costs, 1.0, allowed, visited)
    assert result.status == "optimal"
    assert not set(result.views) & set(visited + forbidden)
    # costs are rounded to 1/1000 of the largest inside CP-SAT
    assert result.objective == pytest.approx(best, abs=len(allowed) * costs.max() / 1000)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("target", [0.6, 0.85])
def test_partial_cover_matches_brute_force(seed, target):
    matrix = _random_instance(200 + seed, n_views=8, density=0.25)
    result = solve_set_cover(matrix, target_coverage=target, visited=[3], num_workers=2)
    best = _brute_min_cost(matrix, np.ones(8), target, [v for v in range(8) if v != 3], [3])
    assert result.status in ("optimal", "trivial")
    assert result.objective == best
    assert result.covered_fraction >= target - 1e-12


@pytest.mark.parametrize("seed", range(6))
def test_max_coverage_matches_brute_force(seed):
    matrix = _random_instance(300 + seed, n_views=9, density=0.2)
    result = solve_set_cover(matrix, max_views=2, num_workers=2)
    best = _brute_max_coverage(matrix, list(range(9)), 2)
    assert result.status == "optimal"
    assert len(result.views) <= 2
    assert result.objective == best
    assert matrix[list(result.views)].any(axis=0).sum() == best


@pytest.mark.parametrize("seed", range(6))
def test_reductions_do_not_change_the_optimum(seed):
    matrix = _random_instance(400 + seed, n_views=10, n_voxels=60, density=0.25)
    matrix = np.concatenate([matrix, matrix[:, :20]], axis=1)  # identical voxel columns
    matrix = np.concatenate([matrix, matrix[:2] & matrix[2:4]], axis=0)  # dominated views
    fast = solve_set_cover(matrix, num_workers=2)
    plain = solve_set_cover(matrix, num_workers=2, reduce=False)
    assert fast.objective == plain.objective
    assert fast.n_variables <= plain.n_variables and fast.n_constraints < plain.n_constraints


def test_greedy_hint_is_a_cover():
    matrix = _random_instance(7, n_views=12, n_voxels=80)
    cols = matrix.any(axis=0)
    chosen = greedy_cover(matrix[:, cols], np.ones(cols.sum(), int), np.ones(12), need=cols.sum())
    assert matrix[chosen][:, cols].any(axis=0).all()


def test_visited_views_that_see_everything_leave_nothing_to_do():
    matrix = np.array([[1, 1, 1, 0], [0, 1, 0, 0], [1, 0, 1, 0]], dtype=bool)
    result = solve_set_cover(matrix, visited=[0])
    assert result.status == "trivial" and result.views == () and result.objective == 0
    assert result.uncoverable == 1 and result.covered_fraction == 1.0


def test_every_view_forbidden_raises():
    matrix = np.eye(3, dtype=bool)
    with pytest.raises(PlanningError):
        solve_set_cover(matrix, forbidden=[0, 1, 2])


def test_forbidden_view_that_alone_sees_a_voxel_makes_it_uncoverable():
    matrix = np.array([[1, 1, 0], [0, 1, 1]], dtype=bool)
    result = solve_set_cover(matrix, forbidden=[1])
    assert result.views == (0,) and result.uncoverable == 1


@pytest.mark.parametrize(
    "kwargs",
    [dict(visited=[5]), dict(forbidden=[-1]), dict(costs=[1.0, 0.0]), dict(costs=[1.0]),
     dict(target_coverage=0.0), dict(target_coverage=1.5), dict(max_views=0),
     dict(time_limit_s=0), dict(num_workers=0)],
)
def test_bad_arguments_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        solve_set_cover(np.eye(2, dtype=bool), **kwargs)


def test_empty_view_space_raises_value_error():
    with pytest.raises(ValueError):
        solve_set_cover(np.zeros((0, 4), dtype=bool))


def _brute_group_min_cost(matrix, costs, group, targets):
    """Cheapest subset of views reaching every group's own target of its coverable voxels."""
    coverable = matrix.any(axis=0)
    need = [int(np.ceil(t * (coverable & (group == g)).sum() - 1e-9)) for g, t in enumerate(targets)]
    best = np.inf
    for r in range(matrix.shape[0] + 1):
        for subset in itertools.combinations(range(matrix.shape[0]), r):
            covered = matrix[list(subset)].any(axis=0) if subset else np.zeros(matrix.shape[1], bool)
            if all((covered & (group == g)).sum() >= k for g, k in enumerate(need)):
                best = min(best, sum(costs[v] for v in subset))
    return best


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_group_targets_match_brute_force(seed):
    matrix = _random_instance(seed, n_views=9, n_voxels=45)
    rng = np.random.default_rng(100 + seed)
    group = rng.integers(0, 3, size=45)
    costs = rng.uniform(0.5, 2.0, size=9)
    targets = [0.6, 0.9, 0.75]
    result = solve_set_cover(matrix, costs=costs, groups=group, group_targets=targets)
    assert result.status == "optimal"
    assert result.objective == pytest.approx(_brute_group_min_cost(matrix, costs, group, targets), rel=1e-3)
    covered = matrix[list(result.views)].any(axis=0)
    coverable = matrix.any(axis=0)
    for g, t in enumerate(targets):
        assert (covered & (group == g)).sum() >= np.ceil(t * (coverable & (group == g)).sum() - 1e-9)


def test_group_targets_are_not_one_pooled_target():
    # Group 0: voxels 0-9 seen only by view 0; group 1: voxels 10-11 seen only by view 1.
    # Pooled, 80 % of the 12 voxels (10) is reached by view 0 alone; per group both views are needed.
    matrix = np.zeros((2, 12), dtype=bool)
    matrix[0, :10] = True
    matrix[1, 10:] = True
    group = np.array([0] * 10 + [1] * 2)
    assert solve_set_cover(matrix, target_coverage=0.8).views == (0,)
    assert solve_set_cover(matrix, groups=group, group_targets=[0.8, 0.8]).views == (0, 1)
    greedy = greedy_cover(matrix, np.ones(12, dtype=np.int64), np.ones(2), need=0,
                          group_needs=(group, np.array([8, 2])))
    assert greedy.tolist() == [True, True]


def test_group_targets_of_one_give_the_plain_full_cover():
    matrix = _random_instance(7)
    group = np.arange(40) % 2
    plain = solve_set_cover(matrix, deterministic=True)
    grouped = solve_set_cover(matrix, groups=group, group_targets=[1.0, 1.0], deterministic=True)
    assert grouped.views == plain.views and grouped.objective == plain.objective


@pytest.mark.parametrize("kwargs, message", [
    ({"groups": np.zeros(40, dtype=int)}, "groups and group_targets must be given together"),
    ({"groups": np.zeros(39, dtype=int), "group_targets": [1.0]}, "groups must hold one integer per voxel"),
    ({"groups": np.full(40, 2), "group_targets": [1.0]}, r"groups must lie in \[0, 1\)"),
    ({"groups": np.zeros(40, dtype=int), "group_targets": [1.5]}, "group_targets must lie in"),
    ({"groups": np.zeros(40, dtype=int), "group_targets": [1.0], "max_views": 2}, "cannot be combined with max_views"),
])
def test_group_targets_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        solve_set_cover(_random_instance(0), **kwargs)


def _naive_greedy(patterns, weights, costs, need):
    """Reference greedy: a Python loop over views and columns, first best view on ties."""
    chosen, covered = [], set()
    while sum(weights[u] for u in covered) < need:
        best, best_score = None, 0.0
        for v in range(len(patterns)):
            if v in chosen:
                continue
            gain = sum(int(weights[u]) for u in range(patterns.shape[1]) if patterns[v, u] and u not in covered)
            if gain > 0 and gain / costs[v] > best_score:
                best, best_score = v, gain / costs[v]
        if best is None:
            break
        chosen.append(best)
        covered |= {u for u in range(patterns.shape[1]) if patterns[best, u]}
    return chosen


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_steps_match_a_naive_loop_on_weighted_columns(seed):
    rng = np.random.default_rng(seed)
    patterns = rng.random((15, 50)) < 0.2
    weights = rng.integers(1, 40, size=50)
    costs = rng.uniform(0.5, 2.0, size=15)
    need = int(0.8 * weights[patterns.any(axis=0)].sum())
    # The fast greedy's forward picks are the naive loop's; its reverse pass may only drop some.
    naive = _naive_greedy(patterns, weights, costs, need)
    fast = greedy_cover(patterns, weights, costs, need=need)
    assert set(np.flatnonzero(fast)) <= set(naive)
    got = weights[patterns[fast].any(axis=0)].sum()
    assert got >= need


def _brute_redundant_min_cost(matrix, costs, target, allowed, visited, r, group=None, targets=None):
    """Cheapest subset of the allowed views after which ``target`` of the coverable voxels are
    each seen by min(r, views that can see them) visited or chosen views (per group with
    ``group``/``targets``)."""
    n_visited = matrix[visited].sum(axis=0) if visited else np.zeros(matrix.shape[1], int)
    demand = np.minimum(r, n_visited + matrix[allowed].sum(axis=0))
    coverable = demand > 0
    if group is None:
        group, targets = np.zeros(matrix.shape[1], int), [target]
    need = [int(np.ceil(t * (coverable & (group == g)).sum() - 1e-9)) for g, t in enumerate(targets)]
    best = np.inf
    for k in range(len(allowed) + 1):
        for subset in itertools.combinations(allowed, k):
            seen = n_visited + (matrix[list(subset)].sum(axis=0) if subset else 0)
            ok = coverable & (seen >= demand)
            if all((ok & (group == g)).sum() >= n for g, n in enumerate(need)):
                best = min(best, sum(costs[v] for v in subset))
    return best


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("redundancy", [2, 3])
def test_redundant_full_cover_matches_brute_force(seed, redundancy):
    matrix = _random_instance(500 + seed, n_views=9, density=0.3)
    visited = [0]
    result = solve_set_cover(matrix, visited=visited, forbidden=[4], redundancy=redundancy, num_workers=2)
    allowed = [v for v in range(9) if v not in (0, 4)]
    best = _brute_redundant_min_cost(matrix, np.ones(9), 1.0, allowed, visited, redundancy)
    assert result.status == "optimal"
    assert result.objective == best == len(result.views)
    # every voxel is seen by as many of the chosen and visited views as it can be
    seen = matrix[list(result.views) + visited].sum(axis=0)
    able = matrix[allowed + visited].sum(axis=0)
    assert np.all(seen >= np.minimum(redundancy, able))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("target", [0.6, 0.9])
def test_redundant_partial_cover_matches_brute_force(seed, target):
    rng = np.random.default_rng(600 + seed)
    matrix = _random_instance(600 + seed, n_views=9, density=0.3)
    costs = rng.uniform(0.5, 2.0, size=9)
    result = solve_set_cover(matrix, visited=[2], costs=costs, target_coverage=target, redundancy=2,
                             num_workers=2)
    best = _brute_redundant_min_cost(matrix, costs, target, [v for v in range(9) if v != 2], [2], 2)
    assert result.status in ("optimal", "trivial")
    assert result.objective == pytest.approx(best, abs=9 * costs.max() / 1000)


@pytest.mark.parametrize("seed", range(4))
def test_redundant_group_targets_match_brute_force(seed):
    matrix = _random_instance(700 + seed, n_views=9, n_voxels=45, density=0.35)
    group = np.random.default_rng(seed).integers(0, 3, size=45)
    targets = [0.7, 0.9, 0.8]
    result = solve_set_cover(matrix, groups=group, group_targets=targets, redundancy=2, num_workers=2)
    best = _brute_redundant_min_cost(matrix, np.ones(9), None, list(range(9)), [], 2, group, targets)
    assert result.status == "optimal"
    assert result.objective == best


@pytest.mark.parametrize("seed", range(4))
def test_redundant_max_coverage_matches_brute_force(seed):
    matrix = _random_instance(900 + seed, n_views=8, density=0.3)
    demand = np.minimum(2, matrix.sum(axis=0))
    result = solve_set_cover(matrix, max_views=3, redundancy=2, num_workers=2)
    best = max(int(((matrix[list(s)].sum(axis=0) >= demand) & (demand > 0)).sum())
               for s in itertools.combinations(range(8), 3))
    assert result.status == "optimal" and len(result.views) <= 3
    assert result.objective == best


@pytest.mark.parametrize("seed", range(6))
def test_reductions_do_not_change_the_redundant_optimum(seed):
    matrix = _random_instance(800 + seed, n_views=10, n_voxels=60, density=0.3)
    matrix = np.concatenate([matrix, matrix[:, :20]], axis=1)  # identical voxel columns
    matrix = np.concatenate([matrix, matrix[:2] & matrix[2:4]], axis=0)  # dominated views
    for visited in ([], [5]):
        fast = solve_set_cover(matrix, visited=visited, redundancy=2, num_workers=2)
        plain = solve_set_cover(matrix, visited=visited, redundancy=2, num_workers=2, reduce=False)
        assert fast.status == plain.status == "optimal"
        assert fast.objective == plain.objective
        assert fast.n_constraints < plain.n_constraints


def test_a_dominated_view_can_be_the_second_view_a_voxel_needs():
    # View 1 sees a subset of view 0's voxels: a plain cover drops it, a redundant one needs it.
    matrix = np.array([[1, 1, 1, 1], [1, 1, 0, 0], [0, 0, 1, 1]], dtype=bool)
    assert solve_set_cover(matrix).views == (0,)
    assert solve_set_cover(matrix, redundancy=2).views == (0, 1, 2)
    # a voxel only one view sees asks for that one view only
    lone = np.array([[1, 1, 0], [0, 1, 0], [0, 0, 1]], dtype=bool)
    assert solve_set_cover(lone, redundancy=2).views == (0, 1, 2)
    assert solve_set_cover(lone, redundancy=3).objective == 3


def test_redundancy_counts_the_visited_views():
    matrix = np.array([[1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]], dtype=bool)
    # View 3 visited: every voxel needs one more of views 0-2; views 0 and 1 suffice.
    result = solve_set_cover(matrix, visited=[3], redundancy=2, deterministic=True)
    assert result.objective == 2 and result.covered_fraction == 1.0
    seen = matrix[list(result.views) + [3]].sum(axis=0)
    assert np.all(seen >= 2)
    assert solve_set_cover(matrix, visited=[3]).status == "trivial"


def test_redundancy_one_is_the_plain_cover():
    matrix = _random_instance(9, n_views=10, n_voxels=60)
    plain = solve_set_cover(matrix, target_coverage=0.9, deterministic=True)
    one = solve_set_cover(matrix, target_coverage=0.9, deterministic=True, redundancy=1)
    assert one.views == plain.views and one.n_constraints == plain.n_constraints


def test_greedy_with_demands_meets_them():
    matrix = _random_instance(11, n_views=12, n_voxels=80, density=0.35)
    cols = matrix.sum(axis=0) >= 2
    demand = np.full(int(cols.sum()), 2)
    chosen = greedy_cover(matrix[:, cols], np.ones(cols.sum(), int), np.ones(12), need=int(cols.sum()),
                          demand=demand)
    assert np.all(matrix[chosen][:, cols].sum(axis=0) >= 2)
    # the reverse pass leaves no view whose removal keeps every demand met
    for v in np.flatnonzero(chosen):
        rest = chosen.copy()
        rest[v] = False
        assert not np.all(matrix[rest][:, cols].sum(axis=0) >= 2)


@pytest.mark.parametrize("redundancy", [0, 4, -1])
def test_redundancy_out_of_range_raises(redundancy):
    with pytest.raises(ValueError, match=r"redundancy must be in \[1, 3\]"):
        solve_set_cover(_random_instance(0), redundancy=redundancy)


def _brute_full_cover_size(matrix):
    for k in range(1, matrix.shape[0] + 1):
        if any(matrix[list(s)].any(axis=0).all() for s in itertools.combinations(range(matrix.shape[0]), k)):
            return k


@pytest.mark.parametrize("seed", [10, 15, 52, 116])
def test_local_search_improves_the_greedy_cover_to_the_optimum(seed):
    # Seeded instances on which the greedy cover is not the smallest; the search (seeded, and
    # stopped by its stall rule, not by the clock) finds the brute-force optimum.
    from tpvp.setcover import _Clock, _local_search

    rng = np.random.default_rng(seed)
    matrix = rng.random((12, 50)) < 0.25
    matrix = matrix[:, matrix.any(axis=0)]
    n = matrix.shape[1]
    weights, costs = np.ones(n, dtype=np.int64), np.ones(12)
    greedy = greedy_cover(matrix, weights, costs, need=n)
    best = _brute_full_cover_size(matrix)
    assert greedy.sum() > best
    found = _local_search(matrix, weights, costs, greedy, np.ones(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                          np.array([n]), clock=_Clock(float("inf"), 0.0, False), seed=0)
    assert found.sum() == best and matrix[found].any(axis=0).all()


@pytest.mark.parametrize("seed", range(4))
def test_local_search_keeps_every_group_target_and_demand(seed):
    from tpvp.setcover import _Clock, _local_search

    rng = np.random.default_rng(40 + seed)
    matrix = rng.random((14, 80)) < 0.3
    matrix = matrix[:, matrix.sum(axis=0) >= 2]
    n = matrix.shape[1]
    weights = rng.integers(1, 5, size=n)
    demand = rng.integers(1, 3, size=n)
    group = rng.integers(0, 3, size=n)
    target = np.array([int(0.9 * weights[group == g].sum()) for g in range(3)])
    costs = rng.uniform(0.5, 2.0, size=14)
    start = greedy_cover(matrix, weights, costs, need=0, group_needs=(group, target), demand=demand)
    found = _local_search(matrix, weights, costs, start, demand, group, target, clock=_Clock(float("inf"), 0.0, False), seed=seed)
    ok = matrix[found].sum(axis=0) >= demand
    assert all(weights[ok & (group == g)].sum() >= target[g] for g in range(3))
    assert costs[found].sum() <= costs[start].sum() + 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_covers_with_the_local_search_still_match_brute_force(seed, monkeypatch):
    import tpvp.setcover as setcover

    monkeypatch.setattr(setcover, "_SEARCH_MIN_CELLS", 0)  # every instance gets the search
    matrix = _random_instance(1000 + seed, n_views=9, density=0.3)
    group = np.random.default_rng(seed).integers(0, 2, size=40)
    result = solve_set_cover(matrix, groups=group, group_targets=[0.8, 0.9], redundancy=2, num_workers=2)
    best = _brute_redundant_min_cost(matrix, np.ones(9), None, list(range(9)), [], 2, group, [0.8, 0.9])
    assert result.status == "optimal" and result.objective == best
    plain = solve_set_cover(matrix, num_workers=2)
    assert plain.status == "optimal" and plain.objective == _brute_full_cover_size(matrix[:, matrix.any(axis=0)])


# --------------------------------------------------------------------------------------------
# Proven bounds: the LP relaxation's, whatever CP-SAT manages in its time


@pytest.fixture
def cp_sat_finds_nothing(monkeypatch):
    """CP-SAT stopped before any solution (as on a starved machine at its time limit)."""
    from ortools.sat.python import cp_model

    monkeypatch.setattr(cp_model.CpSolver, "Solve", lambda self, model, *args: cp_model.UNKNOWN)


def _triangles(n):
    """n disjoint odd cycles: voxels 3k..3k+2, views 3k..3k+2, view 3k+i sees voxels 3k+i and
    3k+(i+1)%3. Every cover takes 2 views per cycle; the LP takes 1.5 (each view at 1/2)."""
    matrix = np.zeros((3 * n, 3 * n), dtype=bool)
    for k in range(n):
        for i in range(3):
            matrix[3 * k + i, [3 * k + i, 3 * k + (i + 1) % 3]] = True
    return matrix


def test_lp_bound_of_odd_cycles_is_their_fractional_cover():
    from tpvp.setcover import _lp_relaxation

    n = 4
    relaxation = _lp_relaxation(_triangles(n), np.ones(3 * n, dtype=np.int64), np.full(3 * n, 2.0),
                                need=None, group_needs=None, demand=np.ones(3 * n), time_limit_s=10)
    assert relaxation.bound == pytest.approx(2.0 * 1.5 * n, abs=1e-6)
    assert relaxation.values == pytest.approx(np.full(3 * n, 0.5), abs=1e-6)


def test_stopped_solver_still_returns_the_rounded_lp_bound(cp_sat_finds_nothing):
    # The LP gives 1.5 per cycle (6 in all), rounded up to whole views: 6 <= the optimum 8.
    result = solve_set_cover(_triangles(4), num_workers=2)
    assert result.status == "greedy" and result.timed_out
    assert result.objective == 8 and result.bound == 6


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("case", ["full", "partial", "weighted", "redundant", "groups"])
@pytest.mark.parametrize("lp", ["solved", "out_of_time"])
def test_bound_without_cp_sat_never_exceeds_the_brute_force_optimum(seed, case, lp, cp_sat_finds_nothing,
                                                                    monkeypatch):
    # "out_of_time": HiGHS gives no duals, so the bound is the quick packing bound.
    import types

    import scipy.optimize

    if lp == "out_of_time":
        monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, **k: types.SimpleNamespace(status=1, ineqlin=None))
    rng = np.random.default_rng(1100 + seed)
    matrix = _random_instance(1100 + seed, n_views=9, density=0.3)
    costs = rng.uniform(0.5, 3.0, size=9) if case == "weighted" else np.ones(9)
    kwargs = {"num_workers": 2, "visited": [0]}
    if case == "partial":
        kwargs["target_coverage"] = 0.8
    if case == "weighted":
        kwargs["costs"] = costs
    redundancy = 2 if case in ("redundant", "groups") else 1
    group, targets = None, None
    if case == "groups":
        group, targets = rng.integers(0, 2, size=40), [0.7, 0.9]
        kwargs.update(groups=group, group_targets=targets)
    result = solve_set_cover(matrix, redundancy=redundancy, **kwargs)
    best = _brute_redundant_min_cost(matrix, costs, kwargs.get("target_coverage", 1.0), list(range(1, 9)), [0],
                                     redundancy, group, targets)
    assert 0 < result.bound <= best + 1e-9
    assert result.objective >= best - 1e-9
    assert result.status in ("optimal", "greedy")  # nothing but the greedy cover and the LP
    assert (result.status == "optimal") == (result.objective <= result.bound + 1e-9)


def _lp_optimum(matrix, target=1.0):
    """The LP relaxation's optimum (unit costs, every voxel coverable) by linprog on the
    unreduced matrix."""
    from scipy.optimize import linprog

    n_views, n_voxels = matrix.shape
    need = int(np.ceil(target * n_voxels - 1e-9))
    a_ub = np.block([[-matrix.T.astype(float), np.eye(n_voxels)], [np.zeros((1, n_views)), -np.ones((1, n_voxels))]])
    b_ub = np.concatenate([np.zeros(n_voxels), [-need]])
    c = np.concatenate([np.ones(n_views), np.zeros(n_voxels)])
    return linprog(c, A_ub=sp.csr_matrix(a_ub), b_ub=b_ub, bounds=(0, 1), method="highs").fun


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("target", [1.0, 0.95])
def test_large_problem_steps_with_cp_sat_stopped_early_carry_the_lp_bound(seed, target, monkeypatch,
                                                                          cp_sat_finds_nothing):
    # Every instance takes the large-problem steps (LP, CP-SAT on its support, search,
    # CP-SAT); CP-SAT returns nothing, so the bound is the LP's rounded up (the reductions keep
    # the LP's optimum), and the cover the greedy one or the search's.
    import tpvp.setcover as setcover

    monkeypatch.setattr(setcover, "_SEARCH_MIN_CELLS", 0)
    rng = np.random.default_rng(1200 + seed)
    matrix = rng.random((60, 300)) < 0.08
    matrix = matrix[:, matrix.any(axis=0)]
    result = solve_set_cover(matrix, target_coverage=target, num_workers=2)
    assert result.bound == np.ceil(_lp_optimum(matrix, target) - 1e-6) > 0
    assert result.bound <= result.objective == len(result.views)
    assert result.covered_fraction >= target - 1e-12
    assert (result.status == "optimal") == (result.objective == result.bound)


def _blocks(n_blocks=8, block=40, n_small=6, seed=0):
    """Disjoint blocks of voxels, one view seeing each whole block and ``n_small`` views per
    block seeing random halves of it: each block needs a view of its own (the LP's bound is
    ``n_blocks``), and the greedy cover takes the whole-block views."""
    rng = np.random.default_rng(seed)
    matrix = np.zeros((n_blocks * (n_small + 1), n_blocks * block), dtype=bool)
    for b in range(n_blocks):
        cols = slice(b * block, (b + 1) * block)
        matrix[b, cols] = True
        for k in range(n_small):
            matrix[n_blocks + b * n_small + k, cols] = rng.random(block) < 0.5
    return matrix


def test_cover_that_meets_the_lp_bound_is_optimal_without_cp_sat(monkeypatch):
    import tpvp.setcover as setcover
    from ortools.sat.python import cp_model

    def fail(self, model, *args):
        raise AssertionError("CP-SAT ran although the LP bound proves the greedy cover")

    monkeypatch.setattr(setcover, "_SEARCH_MIN_CELLS", 0)
    monkeypatch.setattr(cp_model.CpSolver, "Solve", fail)
    result = solve_set_cover(_blocks(), num_workers=2)
    assert result.status == "optimal" and not result.timed_out
    assert result.objective == result.bound == 8 and result.views == tuple(range(8))


def test_lp_guided_greedy_proves_the_cover_the_plain_greedy_misses(monkeypatch):
    # Views 0-2 see blocks of 2, 4 and 8 voxels, views 3 and 4 each half of every block: the
    # greedy cover takes the three blocks, the optimum the two halves, which the LP (value 2)
    # uses alone; priced by their LP values the greedy takes them, and the bound proves them.
    import tpvp.setcover as setcover
    from ortools.sat.python import cp_model

    def fail(self, model, *args):
        raise AssertionError("CP-SAT ran although the LP-guided greedy cover meets the bound")

    matrix = np.zeros((5, 14), dtype=bool)
    for view, block in enumerate([range(0, 2), range(2, 6), range(6, 14)]):
        matrix[view, list(block)] = True
        matrix[3, list(block)[::2]] = True
        matrix[4, list(block)[1::2]] = True
    assert greedy_cover(matrix, np.ones(14, dtype=np.int64), np.ones(5), need=14).sum() == 3
    monkeypatch.setattr(setcover, "_SEARCH_MIN_CELLS", 0)
    monkeypatch.setattr(cp_model.CpSolver, "Solve", fail)
    result = solve_set_cover(matrix, num_workers=2)
    assert result.status == "optimal" and result.views == (3, 4) and result.bound == 2


class _FastClock:
    """A ``time`` module whose clock runs half a second per reading: a machine so loaded that
    every wall-clock limit has passed by the time it is checked."""

    def __init__(self) -> None:
        import time

        self.now = time.perf_counter()

    def perf_counter(self) -> float:
        self.now += 0.5
        return self.now


def test_deterministic_covers_do_not_depend_on_the_wall_clock(monkeypatch):
    import tpvp.setcover as setcover

    # a large problem (10^6 cells): the LP, the local search and CP-SAT all share the limit
    rng = np.random.default_rng(0)
    dense = rng.random((500, 2000)) < 0.01
    dense[rng.integers(0, 500, 2000), np.arange(2000)] = True  # every voxel seen by some view
    matrix = sp.csr_matrix(dense)
    idle = solve_set_cover(matrix, deterministic=True, num_workers=1, time_limit_s=1.0)
    monkeypatch.setattr(setcover, "time", _FastClock())
    loaded = solve_set_cover(matrix, deterministic=True, num_workers=1, time_limit_s=1.0)
    assert (loaded.status, loaded.views, loaded.bound) == (idle.status, idle.views, idle.bound)
    assert matrix[list(idle.views)].sum(axis=0).min() >= 1


def test_deterministic_local_search_counts_moves_not_seconds():
    from tpvp.setcover import _Clock, _local_search

    rng = np.random.default_rng(5)
    matrix = rng.random((30, 200)) < 0.15
    matrix[rng.integers(0, 30, 200), np.arange(200)] = True
    n = matrix.shape[1]
    weights, costs = np.ones(n, dtype=np.int64), np.ones(30)
    start = np.ones(30, dtype=bool)
    args = (matrix, weights, costs, start, np.ones(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.array([n]))
    spent = _local_search(*args, clock=_Clock(0.0, 0.0, False), seed=1)  # a wall clock already past
    assert spent.all()  # no move made
    found = _local_search(*args, clock=_Clock(0.0, 0.0, True), seed=1)  # deterministic: moves, not time
    assert found.sum() < 30 and matrix[found].any(axis=0).all()
    assert np.array_equal(found, _local_search(*args, clock=_Clock(0.0, 0.0, True), seed=1))
