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
