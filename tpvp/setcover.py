"""Set covering optimisation: the least set of views that sees the surface (paper Sec. III-B).

The paper's integer program is

    min  sum_v c_v x_v    s.t.  sum_v I(p, v) x_v >= 1  for every surface voxel p,  x_v in {0, 1}

with unit costs ``c_v = 1``. It is solved here with OR-Tools CP-SAT instead of Gurobi. Before the
solver runs, the problem is reduced without changing its optimum:

* voxels already seen by a visited view (the initial view and the next-best view) are dropped,
  and visited views are not variables (they cover nothing new);
* voxels no allowed view can see are dropped and *reported* (``uncoverable``), so an occluded
  voxel never makes the problem infeasible;
* voxels with identical sets of views ("identical columns" of the view x voxel matrix) are merged
  into one constraint whose weight is their count;
* a view whose voxels are a subset of another view's at no lower cost is dropped (a dominated
  row); for a full cover, a voxel constraint implied by another voxel's (its view set is a
  superset) is dropped too.

Options a robot team needs: forbidden (unreachable) views, per-view costs, a target coverage
below 100 % (minimum cost to reach a fraction of the coverable voxels), a maximum number of
views (maximum coverage: the most voxels within a view budget, ties broken by cost) and a
redundancy ``r`` (a multi-cover: a voxel counts as covered once ``min(r, n)`` of the ``n`` views
that can see it are visited or chosen, so a scanner that loses part of a view's points still
returns it from another view; ``r = 1`` is the paper's cover). With ``r > 1`` a voxel's
constraint is ``sum_v I(p, v) x_v >= d_p`` (its remaining demand ``d_p``, after the visited
views), identical columns merge only with equal demand, a column is implied by another only
when its view set is a superset *and* its demand no larger, and dominated views are dropped
only while every demand is 1 (a dominated view may be the second view a voxel needs).

CP-SAT is given ``num_workers`` explicitly (with 1-2 workers it may not prove optimality in a
minute on 100 x 10k instances), a time limit, and a greedy solution as a hint; the result says
whether the solution is proven ``optimal`` or only ``feasible`` and carries a proven bound.

Minimum-cost covers also get the bound of the linear-programming relaxation (``x_v`` and the
covered indicators in [0, 1], solved with HiGHS through ``scipy.optimize.linprog``): by weak
duality any non-negative duals ``lambda`` of the constraints ``A z <= b`` give the bound
``-lambda b + sum_j min(0, c_j + (A^T lambda)_j)``, so the bound taken from HiGHS's duals holds
whatever their accuracy, and under equal costs it is rounded up to whole views (when HiGHS
runs out of time, a packing or knapsack bound from a few numpy passes stands in). On a large
reduced problem (a crop row, a 1000-candidate space; CP-SAT there often stops with the greedy
hint and no bound) the stage runs

1. the greedy cover, then the LP relaxation (its bound; a share of the time);
2. the greedy cover again with each view priced ``c_v / (x_v + 0.05)`` by its LP value, then
   CP-SAT on the small problem of the views the LP uses (its support) and the best cover's,
   started from that cover: the LP's support usually holds a cover as small as the optimum's;
3. the local search on the best cover so far (take a few overlapping views out, put views back
   greedily, drop those no longer needed, keep the result when it costs no more; it stops once
   moves stop paying or the cover meets the bound);
4. CP-SAT on the whole problem from the best cover, told the bound (so a cover that meets it is
   proven at once),

and stops as soon as a cover's cost meets the bound (then it is ``optimal``). A smaller
problem goes to CP-SAT as it is, and gets the LP bound only when CP-SAT stops unproven. The
view-budget variant (maximum coverage) uses CP-SAT alone.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Annotated, Sequence

import numpy as np
import scipy.sparse as sp
from pydantic import BaseModel, ConfigDict, Field

from tpvp.bounds import MAX_COUNT, MAX_MAGNITUDE, MAX_WORKERS, REQUEST_TIME_LIMIT
from tpvp.errors import PlanningError, SolverError

__all__ = [
    "MAX_REDUNDANCY",
    "CoverResult",
    "SetCoverConfig",
    "greedy_cover",
    "solve_set_cover",
]

#: Fraction of ``time_limit_s`` kept back from CP-SAT for stopping its workers and building the
#: result (measured: about 0.5 s of a 10 s limit on a 2-core machine running 20 other jobs).
_STOP_RESERVE = 0.05

#: Integer resolution of per-view costs handed to CP-SAT (costs are scaled so the largest is this).
_COST_SCALE = 1000

#: Most of the time left after CP-SAT on the LP's support the local search may spend on the
#: whole problem's hint (on a 5-plant crop row of 1000 candidates CP-SAT returned the greedy
#: cover after 3-5 s, while the search found covers 3-4 views smaller within a second).
_SEARCH_SHARE = 0.5

#: Reduced minimum-cost problems of at least this many view x column cells get the large-problem
#: steps (LP, CP-SAT on its support, local search); below it CP-SAT proves the optimum of the
#: planning benchmark's single-plant covers (32-63 views, at most 180k cells) within a fraction
#: of a second, and the steps would only add their time (and may return another optimal cover).
_SEARCH_MIN_CELLS = 1_000_000

#: Most of the time left after the greedy cover the LP relaxation may take on a large problem
#: (HiGHS takes 0.6-0.9 CPU s on a 1000-candidate space's 995 x 3000 reduced problem).
_LP_SHARE = 0.6

#: Most of the time left after the LP the CP-SAT run on the LP's support may take (on a
#: 1000-candidate space, about 90 views and 2500 merged columns: 0.3-1 s to its optimum).
_SUPPORT_SHARE = 0.5

#: The LP-guided greedy cover prices a view ``c_v / (x_v + this)`` (``x_v`` its LP value), so
#: the views the LP uses go first (on a 1000-candidate box: 31 views, the optimum, against the
#: plain greedy's 37).
_GUIDED_OFFSET = 0.05

#: An LP value above this puts the view in the LP's support.
_SUPPORT_MIN = 1e-6

#: The local search stops after this many moves in a row that found no cheaper cover.
_SEARCH_STALL = 200
#: Deterministic mode: the local search's moves at most (it ends sooner on a stall or at the
#: bound), and how many times its share CP-SAT's wall clock and HiGHS may run on a loaded
#: machine before they are stopped anyway (CP-SAT's own stop is its deterministic time).
_DETERMINISTIC_MOVES = 4 * _SEARCH_STALL
_DETERMINISTIC_GUARD = 10.0

#: Views the local search takes out of the cover at a time (the range it draws from).
_SEARCH_MOVE = (2, 5)

#: Largest accepted ``redundancy`` (views per voxel).
MAX_REDUNDANCY = 3


class SetCoverConfig(BaseModel):
    """Options of the set covering stage (paper Sec. III-B)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    time_limit_s: Annotated[float, REQUEST_TIME_LIMIT] = Field(
        10.0, gt=0, le=MAX_MAGNITUDE, description="Wall-clock limit of the set cover stage in seconds, reductions "
        "included; CP-SAT gets the rest (released code: 10 s for the solver)."
    )
    num_workers: int = Field(
        8,
        ge=1,
        le=MAX_WORKERS,
        description="CP-SAT search workers. Set explicitly: with 1-2 workers CP-SAT may not prove "
        "optimality of a 100 x 10k cover within a minute (docs/method.md#engineering-facts-measured-on-the-projects-2-core-machines).",
    )
    target_coverage: float = Field(
        0.995,
        gt=0,
        le=1,
        description="Fraction of the coverable surface voxels the views must see (the paper: 1, "
        "preset `paper`).",
    )
    max_views: int | None = Field(
        None,
        ge=1,
        le=MAX_COUNT,
        description="View budget; when set the stage maximises coverage within it instead.",
    )
    redundancy: int = Field(
        1, ge=1, le=MAX_REDUNDANCY,
        description="Views each surface voxel must be seen by (fewer where fewer views can see it) "
        "for it to count toward target_coverage: 2 makes the plan robust to a scanner that loses "
        "points of a view (dropout), at the price of more views; 1 is the paper's cover.",
    )
    reduce: bool = Field(True, description="Apply the exact problem reductions before solving.")
    seed: int = Field(0, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, description="CP-SAT random seed.")
    deterministic: bool = Field(
        False, description="The same input always gives the same cover, under any machine load: "
        "CP-SAT's workers interleaved in fixed batches (its `interleave_search`) and stopped by "
        "its deterministic time instead of the wall clock (time_limit_s then counts deterministic "
        "seconds, about wall seconds on an idle machine), the local search by its moves. Otherwise "
        "parallel workers race and a loaded machine stops the search sooner, so among several "
        "good covers any may come back. Slower on hard partial covers."
    )

    def solver_options(self) -> dict:
        """The keyword arguments of :func:`solve_set_cover` every caller takes from this config
        as they are (the limit, target and budget each caller sets itself)."""
        return {"num_workers": self.num_workers, "reduce": self.reduce, "seed": self.seed,
                "deterministic": self.deterministic, "redundancy": self.redundancy}


@dataclass(frozen=True)
class CoverResult:
    """The views chosen by :func:`solve_set_cover`.

    Attributes:
        status: ``"optimal"`` (proven by CP-SAT, or the cover's cost meets ``bound``),
            ``"feasible"`` (optimality not proven within the time limit; CP-SAT's best cover,
            or the local search's), ``"greedy"`` (CP-SAT found no cover in time and nothing
            improved the greedy one, which is returned) or ``"trivial"`` (nothing left to
            cover, no view chosen).
        objective: Total cost of the chosen views (their number under unit costs); in the
            maximum-coverage variant, the number of newly covered voxels.
        bound: A proven bound on ``objective`` (a lower bound when minimising cost: the best
            of CP-SAT's and the LP relaxation's; an upper bound when maximising coverage, from
            CP-SAT or the voxel count); equals ``objective`` when optimal.
        views: Chosen view indices (rows of the visibility matrix), ascending; visited views are
            not included.
        covered_fraction: Fraction of the coverable voxels seen by the visited and chosen views
            (at least once, whatever the redundancy).
        uncoverable: Number of voxels that no visited or allowed view sees (reported, not
            covered).
        n_voxels: Number of voxels (columns) of the input matrix.
        n_constraints: Number of voxel constraints after the reductions.
        n_variables: Number of view variables after the reductions.
        seconds: Wall-clock time of the whole call.
        timed_out: True when the time limit stopped the solver before proving optimality.
    """

    status: str
    objective: float
    bound: float
    views: tuple[int, ...]
    covered_fraction: float
    uncoverable: int
    n_voxels: int
    n_constraints: int
    n_variables: int
    seconds: float
    timed_out: bool


def solve_set_cover(
    visibility: sp.spmatrix | np.ndarray,
    *,
    visited: Sequence[int] = (),
    forbidden: Sequence[int] = (),
    costs: Sequence[float] | np.ndarray | None = None,
    target_coverage: float = 1.0,
    max_views: int | None = None,
    time_limit_s: float = 10.0,
    num_workers: int = 8,
    reduce: bool = True,
    seed: int = 0,
    deterministic: bool = False,
    groups: Sequence[int] | np.ndarray | None = None,
    group_targets: Sequence[float] | None = None,
    redundancy: int = 1,
) -> CoverResult:
    """Choose the cheapest set of views that covers the surface voxels.

    Args:
        visibility: (V, S) boolean matrix (scipy sparse or dense), ``visibility[v, p]`` true when
            view ``v`` sees surface voxel ``p`` (the indicator I(p, v) of paper Eq. 3).
        visited: View indices already captured; their voxels count as covered.
        forbidden: View indices that must not be chosen (unreachable poses).
        costs: (V,) positive per-view costs; ``None`` means 1 each (the paper's objective).
        target_coverage: Fraction in (0, 1] of the coverable voxels that must end up covered,
            counting those the visited views already see.
        max_views: If given, maximise the covered voxels with at most this many new views
            (maximum coverage) instead of minimising cost; ties are broken by lower cost.
        time_limit_s: Wall-clock limit of the call in seconds: the solving steps share what
            the checks and reductions leave of 95 % of it (CP-SAT at least 0.05 s; the rest is
            kept for stopping the solver, a small problem's LP bound and building the result),
            then the best cover found is returned with its bound.
        num_workers: CP-SAT search workers.
        reduce: Apply the exact reductions described in the module docstring.
        seed: CP-SAT random seed.
        deterministic: The same input gives the same cover under any machine load: CP-SAT's
            workers interleaved in fixed batches and stopped by deterministic time (its share of
            the limit, about seconds on an idle machine; a loaded one takes longer), the local
            search limited by moves (see :class:`SetCoverConfig`).
        groups: Optional (S,) integer group of every voxel in ``[0, G)`` (a crop row: the
            plant it belongs to). With ``group_targets`` each group must reach its own
            coverage target instead of ``target_coverage`` over all voxels.
        group_targets: (G,) fractions in (0, 1], one per group, of the group's coverable
            voxels that must end up covered. Not combinable with ``max_views``.
        redundancy: Views in ``[1, MAX_REDUNDANCY]`` a voxel must be seen by (visited views
            included) to count as covered toward the targets; a voxel that only ``n < r``
            allowed or visited views see asks for all ``n``. ``covered_fraction`` in the
            result still counts the voxels seen at least once.

    Returns:
        A :class:`CoverResult`.

    Raises:
        ValueError: On a malformed matrix, out-of-range indices, non-positive costs or options.
        PlanningError: When every view not visited is forbidden while some voxel is unseen.
        SolverError: When CP-SAT reports the model invalid or fails without any solution.
    """
    start = time.perf_counter()
    matrix = _as_bool_csr(visibility)
    n_views, n_voxels = matrix.shape
    visited_idx = _indices(visited, n_views, "visited")
    forbidden_idx = _indices(forbidden, n_views, "forbidden")
    cost = _costs(costs, n_views)
    if not 0.0 < float(target_coverage) <= 1.0:
        raise ValueError(f"target_coverage must be in (0, 1], got {target_coverage!r}")
    if max_views is not None and int(max_views) < 1:
        raise ValueError(f"max_views must be >= 1, got {max_views!r}")
    if time_limit_s <= 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s!r}")
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers!r}")

    if not 1 <= int(redundancy) <= MAX_REDUNDANCY:
        raise ValueError(f"redundancy must be in [1, {MAX_REDUNDANCY}], got {redundancy!r}")
    redundancy = int(redundancy)

    group_of = _groups(groups, group_targets, n_voxels, max_views)

    allowed = np.ones(n_views, dtype=bool)
    allowed[forbidden_idx] = False
    allowed[visited_idx] = False

    # Per voxel: how many visited / allowed views see it, and how many it asks for.
    n_visited = _count(matrix, visited_idx, n_voxels)
    n_allowed = _count(matrix, np.flatnonzero(allowed), n_voxels)
    demand = np.minimum(redundancy, n_visited + n_allowed)
    coverable = demand > 0
    n_coverable = int(coverable.sum())
    uncoverable = n_voxels - n_coverable
    seen_visited = n_visited > 0
    done = coverable & (n_visited >= demand)  # what counts toward the target already
    open_voxels = coverable & ~done  # what the new views may add (some allowed view sees it)

    # Voxels still to cover for the target (counting what the visited views already cover).
    need = math.ceil(float(target_coverage) * n_coverable - 1e-9) - int(done.sum())
    if group_of is not None:
        # Per-group needs; the total need is their sum, so "nothing needed" reads as before.
        group_need = np.array([
            max(0, math.ceil(float(t) * int(coverable[group_of == g].sum()) - 1e-9)
                - int(done[group_of == g].sum()))
            for g, t in enumerate(group_targets)], dtype=np.int64)
        need = int(group_need.sum())
    if not allowed.any() and len(forbidden_idx) and not seen_visited.all():
        raise PlanningError("every view not yet visited is forbidden, so nothing more can be seen")
    if not open_voxels.any() or (max_views is None and need <= 0):
        return _result("trivial", 0.0, 0.0, (), seen_visited, n_coverable, uncoverable,
                       n_voxels, 0, 0, start, False)

    # Reduced problem: rows = candidate views, columns = merged voxel patterns with weights and
    # their remaining demands (and groups, when the cover has per-group targets).
    view_ids = np.flatnonzero(allowed)
    open_idx = np.flatnonzero(open_voxels)
    sub = matrix[view_ids][:, open_idx].tocsc()
    full_cover = max_views is None and need >= int(open_voxels.sum())
    keys = [(demand - n_visited)[open_idx]]
    grouped = group_of is not None and not full_cover
    if grouped:
        keys.append(group_of[open_idx])  # columns merge only within a group
    patterns, weights, merged = _merge_identical_columns(sub, np.vstack(keys), enabled=reduce)
    col_demand = merged[0]
    column_group = merged[1] if grouped else None
    single = bool(np.all(col_demand == 1))
    keep_views = _undominated_views(patterns, cost[view_ids], enabled=reduce and single)
    view_ids, patterns = view_ids[keep_views], patterns[keep_views]
    full_cover = max_views is None and need >= int(weights.sum())
    if full_cover and reduce:
        keep_cols = _unimplied_columns(patterns, col_demand)
        patterns, weights, col_demand = patterns[:, keep_cols], weights[keep_cols], col_demand[keep_cols]
    group_needs = None if full_cover or column_group is None else (column_group, group_need)

    view_cost = cost[view_ids]
    hint = greedy_cover(patterns, weights, view_cost, need=need, max_views=max_views,
                        group_needs=group_needs, demand=col_demand)
    # The limit bounds the whole call: the stages share what the reductions left of it, less a
    # reserve for the solver's shutdown and the epilogue (both slow on a loaded machine); the
    # solver's share is counted after its model is built.
    clock = _Clock(start + (1.0 - _STOP_RESERVE) * time_limit_s, (1.0 - _STOP_RESERVE) * time_limit_s,
                   deterministic)
    model = dict(need=None if full_cover else need, group_needs=group_needs, demand=col_demand)
    solver = dict(num_workers=num_workers, seed=seed, clock=clock)
    if max_views is None and patterns.size >= _SEARCH_MIN_CELLS:
        chosen, status, objective, bound, timed_out = _solve_large(
            patterns, weights, view_cost, hint, **model, **solver)
    else:
        chosen, status, objective, bound, timed_out = _solve_cp_sat(
            patterns, weights, view_cost, hint, max_views=max_views, **model, **solver)
        if max_views is None and status != "optimal":
            # CP-SAT stopped unproven: the LP's bound, in what the reserve leaves (a small
            # problem's LP takes milliseconds).
            reserve = time_limit_s * (_DETERMINISTIC_GUARD if deterministic else 1.0)
            relaxation = _lp_relaxation(patterns, weights, view_cost, **model,
                                        time_limit_s=max(0.05, start + reserve - time.perf_counter()))
            status, bound = _with_bound(status, objective, bound, relaxation.bound, view_cost)
            timed_out = status != "optimal"
    if status == "greedy" and objective < float(view_cost[hint].sum()) - 1e-9:
        status = "feasible"  # CP-SAT found nothing in time, but the search or the LP's steps improved the hint
    views = tuple(sorted(int(v) for v in view_ids[chosen]))
    covered = seen_visited | (_count(matrix, np.asarray(views, dtype=np.int64), n_voxels) > 0)
    return _result(status, objective, bound, views, covered, n_coverable, uncoverable, n_voxels,
                   patterns.shape[1], patterns.shape[0], start, timed_out)


def greedy_cover(
    patterns: np.ndarray,
    weights: np.ndarray,
    costs: np.ndarray,
    *,
    need: int,
    max_views: int | None = None,
    group_needs: tuple[np.ndarray, np.ndarray] | None = None,
    demand: np.ndarray | None = None,
) -> np.ndarray:
    """Greedy set cover: repeatedly take the view with the most new weight per cost.

    Args:
        patterns: (V, U) boolean array, view ``v`` sees voxel group ``u``.
        weights: (U,) positive integer voxel counts per group.
        costs: (V,) positive view costs.
        need: Weight to reach; ignored when ``max_views`` is given (the budget is filled).
        max_views: Optional view budget.
        group_needs: Optional ``(group (U,) int, need (G,) int)``: each group's columns must
            reach its own weight instead of ``need`` over all; a view's gain then counts only
            the groups still short.
        demand: Optional (U,) views each column needs (default 1): a column counts once that
            many chosen views see it, and a view's gain on it is its weight over the views it
            still needs.

    Returns:
        (V,) boolean selection. Redundant views (whose removal keeps the target) are dropped
        in a reverse pass when minimising cost.
    """
    patterns = np.asarray(patterns, dtype=bool)
    weights = np.asarray(weights, dtype=np.int64)
    n_views, n_cols = patterns.shape
    demand = np.ones(n_cols, dtype=np.int64) if demand is None else np.asarray(demand, dtype=np.int64)
    # With a view budget the greedy fills it: every column is then the target.
    group, target = _targets(weights, int(weights.sum()) if max_views is not None else need, group_needs)
    chosen = np.zeros(n_views, dtype=bool)
    seen = np.zeros(n_cols, dtype=np.int64)  # chosen views seeing each column
    budget = n_views if max_views is None else min(int(max_views), n_views)
    dense = patterns.astype(np.float32)  # once: each step's gains are one matrix-vector product
    _fill(patterns, dense, weights, costs, demand, group, target, chosen, seen, budget=budget)
    if max_views is None:
        # Reverse pass: drop the most expensive views that the targets do not need.
        order = np.flatnonzero(chosen)[np.argsort(-costs[chosen], kind="stable")]
        _prune(patterns, weights, demand, group, target, chosen, seen, order)
    return chosen


def _targets(weights: np.ndarray, need: int, group_needs) -> tuple[np.ndarray, np.ndarray]:
    """``(group (U,), target (G,))``: the weight each group's satisfied columns must reach, capped
    at what the group holds; without ``group_needs`` one group of every column and ``need``."""
    if group_needs is None:
        group, need_per_group = np.zeros(len(weights), dtype=np.int64), np.array([int(need)])
    else:
        group, need_per_group = group_needs
    held = np.bincount(group, weights, minlength=len(need_per_group))
    return group, np.minimum(np.asarray(need_per_group, dtype=np.int64), held.astype(np.int64))


def _satisfied_weight(seen, demand, weights, group, n_groups: int) -> np.ndarray:
    """(G,) weight per group of the columns seen by at least their ``demand`` views."""
    ok = seen >= demand
    return np.bincount(group[ok], weights[ok], minlength=n_groups)


def _fill(patterns, dense, weights, costs, demand, group, target, chosen, seen, *, budget: int) -> bool:
    """The greedy forward pass from ``chosen`` (``seen``: its views per column; both grow in
    place): take the view with the most still-needed weight per cost until every group reaches
    its ``target``; False when the budget or the views run out first."""
    while True:
        short = _satisfied_weight(seen, demand, weights, group, len(target)) < target
        if not short.any():
            return True
        if chosen.sum() >= budget:
            return False
        gain = _gains(dense, weights, (seen < demand) & short[group], demand - seen)
        gain[chosen] = 0
        if gain.max() <= 0:
            return False
        best = int(np.argmax(np.where(gain > 0, gain / costs, -np.inf)))
        chosen[best] = True
        seen += patterns[best]


def _prune(patterns, weights, demand, group, target, chosen, seen, order) -> None:
    """Drop, in ``order``, each chosen view the targets do not need (``chosen`` and ``seen``
    shrink in place)."""
    got = _satisfied_weight(seen, demand, weights, group, len(target))
    for v in order:
        lost = patterns[v] & (seen == demand)  # columns that would fall short without v
        loss = np.bincount(group[lost], weights[lost], minlength=len(target))
        if np.all(got - loss >= target):
            chosen[v] = False
            seen -= patterns[v]
            got = got - loss


# --------------------------------------------------------------------------------------------
# Large problems: LP bound, CP-SAT on the LP's support, local search, CP-SAT


class _Clock:
    """The time the solving steps share. On the wall clock, the seconds to ``deadline``
    (perf_counter). Deterministic, a fixed ``budget`` of seconds handed out in shares whatever
    the machine's load: CP-SAT counts its share in deterministic time (about seconds on an idle
    machine), the local search in moves, so the same input gives the same cover."""

    def __init__(self, deadline: float, budget: float, deterministic: bool) -> None:
        self.deadline, self.budget, self.deterministic = float(deadline), float(budget), bool(deterministic)

    def left(self) -> float:
        if self.deterministic:
            return max(0.0, self.budget)
        return max(0.0, self.deadline - time.perf_counter())

    def share(self, fraction: float) -> "_Clock":
        """A clock for a step given ``fraction`` of what is left (deterministic: taken from it)."""
        amount = fraction * self.left()
        if self.deterministic:
            self.budget -= amount
            return _Clock(self.deadline, amount, True)
        return _Clock(time.perf_counter() + amount, amount, False)

    def wall_limit(self) -> float:
        """Seconds a step that only knows the wall clock (HiGHS) may run."""
        return max(0.05, self.left() * (_DETERMINISTIC_GUARD if self.deterministic else 1.0))


def _solve_large(patterns, weights, costs, hint, *, need, group_needs, demand, clock: _Clock, num_workers,
                 seed):
    """The steps of the module docstring for a large minimum-cost problem; returns what
    :func:`_solve_cp_sat` does (chosen mask, status, objective, bound, timed_out)."""
    # 1. LP relaxation: a proven bound, and the views a fractional optimum uses.
    relaxation = _lp_relaxation(patterns, weights, costs, need=need, group_needs=group_needs, demand=demand,
                                time_limit_s=clock.share(_LP_SHARE).wall_limit())
    bound = _rounded_bound(relaxation.bound, costs)
    best = hint.copy()

    def proven() -> bool:
        return float(costs[best].sum()) <= bound + 1e-9

    # 2. The greedy cover again with views priced by their LP values (milliseconds), then CP-SAT
    # on the LP's support and the best cover's views: a small model, quick to solve.
    if not proven() and relaxation.values is not None:
        guided = greedy_cover(patterns, weights, costs / (relaxation.values + _GUIDED_OFFSET),
                              need=int(weights.sum()) if need is None else need, group_needs=group_needs,
                              demand=demand)
        if float(costs[guided].sum()) < float(costs[best].sum()) - 1e-9:
            best = guided
    if not proven() and relaxation.values is not None:
        keep = (relaxation.values > _SUPPORT_MIN) | best
        found = _support_cover(patterns, weights, costs, best, keep, need=need, group_needs=group_needs,
                               demand=demand, lower_bound=bound, clock=clock.share(_SUPPORT_SHARE),
                               num_workers=num_workers, seed=seed)
        if float(costs[found].sum()) < float(costs[best].sum()) - 1e-9:
            best = found
    # 3. Local search on the best cover (it stops once the cover meets the bound).
    if not proven():
        group, target = _targets(weights, int(weights.sum()) if need is None else need, group_needs)
        best = _local_search(patterns, weights, costs, best, demand, group, target,
                             clock=clock.share(_SEARCH_SHARE), seed=seed, floor=bound)
    if proven():
        objective = float(costs[best].sum())
        return best, "optimal", objective, objective, False
    # 4. CP-SAT on the whole problem from the best cover, told the bound.
    return _solve_cp_sat(patterns, weights, costs, best, need=need, max_views=None, group_needs=group_needs,
                         demand=demand, clock=clock, num_workers=num_workers, seed=seed, lower_bound=bound)


def _support_cover(patterns, weights, costs, hint, keep, *, need, group_needs, demand, lower_bound, clock: _Clock,
                   num_workers, seed) -> np.ndarray:
    """(V,) the best cover CP-SAT finds among the ``keep`` views (``hint`` among them) within
    ``clock``; columns that look alike from those views merge into one."""
    rows = np.flatnonzero(keep)
    keys = [demand] if group_needs is None else [demand, group_needs[0]]
    sub, sub_weights, sub_keys = _merge_identical_columns(sp.csc_matrix(patterns[rows]), np.vstack(keys),
                                                          enabled=True, weights=weights)
    seen = sub.any(axis=0)  # a column no kept view sees cannot count
    if need is None and not seen.all():
        return hint.copy()  # cannot happen while the hint, a full cover, is kept
    sub, sub_weights, sub_keys = sub[:, seen], sub_weights[seen], sub_keys[:, seen]
    sub_group_needs = None if group_needs is None else (sub_keys[1], group_needs[1])
    chosen, *_ = _solve_cp_sat(sub, sub_weights, costs[rows], hint[rows], need=need, max_views=None,
                               group_needs=sub_group_needs, demand=sub_keys[0], clock=clock,
                               num_workers=num_workers, seed=seed, lower_bound=lower_bound)
    found = np.zeros(len(keep), dtype=bool)
    found[rows[chosen]] = True
    return found


# --------------------------------------------------------------------------------------------
# LP relaxation


@dataclass(frozen=True)
class _Relaxation:
    """``bound``: a proven lower bound on the cost of every cover (:func:`_quick_bound`'s
    when HiGHS ran out of time); ``values``: (V,) the LP's view values, or None then."""

    bound: float
    values: np.ndarray | None


def _lp_relaxation(patterns, weights, costs, *, need, group_needs, demand, time_limit_s: float) -> _Relaxation:
    """The LP relaxation of the reduced cover, solved by HiGHS within ``time_limit_s``.

    Variables ``z = (x (V), y (U))`` in [0, 1] (``y`` only when ``need`` is given): a full cover
    asks ``sum_v P[v, u] x_v >= demand[u]`` of every column; a partial one ``sum_v P[v, u] x_v
    >= demand[u] y_u`` and, per group, ``sum_u weights[u] y_u >= `` its target. The bound is the
    Lagrangian value of HiGHS's duals (see the module docstring), so it is a lower bound even
    when they are inexact.
    """
    from scipy.optimize import linprog

    n_views, n_cols = patterns.shape
    sees = sp.csr_matrix(np.asarray(patterns, dtype=np.float64).T)  # (U, V)
    demand = np.asarray(demand, dtype=np.float64)
    if need is None:
        a_ub, b_ub, c = -sees, -demand, np.asarray(costs, dtype=np.float64)
    else:
        group, target = _targets(weights, need, group_needs)
        need_rows = sp.csr_matrix((-np.asarray(weights, dtype=np.float64), (group, np.arange(n_cols))),
                                  shape=(len(target), n_cols))
        a_ub = sp.vstack([sp.hstack([-sees, sp.diags(demand)]),
                          sp.hstack([sp.csr_matrix((len(target), n_views)), need_rows])]).tocsr()
        b_ub = np.concatenate([np.zeros(n_cols), -target.astype(np.float64)])
        c = np.concatenate([np.asarray(costs, dtype=np.float64), np.zeros(n_cols)])
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=(0.0, 1.0), method="highs",
                  options={"time_limit": float(time_limit_s)})
    marginals = getattr(getattr(res, "ineqlin", None), "marginals", None)
    if res.status != 0 or marginals is None:  # out of time: the quick bound instead
        return _Relaxation(_quick_bound(patterns, weights, costs, need=need, group_needs=group_needs,
                                        demand=demand), None)
    duals = np.maximum(0.0, -np.asarray(marginals, dtype=np.float64))
    reduced = c + a_ub.T @ duals
    bound = float(-(duals @ b_ub) + np.minimum(0.0, reduced).sum())
    return _Relaxation(max(0.0, bound - 1e-9 * (1.0 + abs(bound))), np.asarray(res.x[:n_views]))


def _quick_bound(patterns, weights, costs, *, need, group_needs, demand) -> float:
    """A proven lower bound on a cover's cost without an LP solve (tens of milliseconds): the
    better of a packing bound and a knapsack bound.

    Packing: dual values ``pi_u >= 0`` are raised column by column, the columns fewest views
    see first, each as far as every view keeps ``c_v - sum_u P[v, u] pi_u >= 0``, so the views'
    terms of the Lagrangian bound vanish; a full cover's bound is then ``sum_u demand[u] pi_u``.
    A partial cover's adds the price ``mu_g`` of each group's covered weight, the best of the
    concave ``mu T_g + sum_u min(0, demand[u] pi_u - mu w_u)`` (at one of its breakpoints).
    Knapsack: a view adds at most ``G_v = sum_u P[v, u] w_u / demand[u]`` to the covered weight,
    so the cover costs at least the cheapest fractional choice of views whose ``G_v`` sum to
    the weight that must be covered (views taken by ``c_v / G_v``).
    """
    packing = _packing_bound(patterns, weights, costs, need=need, group_needs=group_needs, demand=demand)
    weights = np.asarray(weights, dtype=np.float64)
    need_weight = float(weights.sum()) if need is None else float(_targets(weights, need, group_needs)[1].sum())
    gain = np.asarray(patterns, dtype=np.float64) @ (weights / np.asarray(demand, dtype=np.float64))
    useful = gain > 0
    order = np.argsort(costs[useful] / gain[useful], kind="stable")
    gain, cost = gain[useful][order], np.asarray(costs, dtype=np.float64)[useful][order]
    before = np.concatenate([[0.0], np.cumsum(gain)[:-1]])  # weight of the cheaper views
    part = np.clip((need_weight - before) / gain, 0.0, 1.0)
    return max(packing, float(cost @ part) * (1.0 - 1e-9))


def _packing_bound(patterns, weights, costs, *, need, group_needs, demand) -> float:
    """The packing bound of :func:`_quick_bound`."""
    csc = sp.csc_matrix(np.asarray(patterns, dtype=bool))
    demand = np.asarray(demand, dtype=np.float64)
    slack = np.asarray(costs, dtype=np.float64).copy()
    pi = np.zeros(csc.shape[1])
    for u in np.argsort(np.diff(csc.indptr), kind="stable"):
        views = csc.indices[csc.indptr[u]:csc.indptr[u + 1]]
        if len(views):
            pi[u] = max(0.0, float(slack[views].min()))
            slack[views] -= pi[u]
    if need is None:
        return max(0.0, float(pi @ demand) * (1.0 - 1e-9))
    group, target = _targets(weights, need, group_needs)
    bound = 0.0
    for g, t in enumerate(target):
        cols = np.flatnonzero(group == g)
        gain, weight = pi[cols] * demand[cols], np.asarray(weights, dtype=np.float64)[cols]
        order = np.argsort(gain / weight, kind="stable")
        gain, weight = gain[order], weight[order]
        mu = gain / weight  # the breakpoints; at mu the columns up to it pay mu w_u - gain
        values = mu * t - (mu * np.cumsum(weight) - np.cumsum(gain))
        bound += max(0.0, float(values.max(initial=0.0)))
    return bound * (1.0 - 1e-9)


def _rounded_bound(bound: float, costs: np.ndarray) -> float:
    """``bound`` rounded up to whole views when every view costs the same (a cover's cost is
    then a multiple of that cost)."""
    if costs.size and np.all(costs == costs[0]):
        return math.ceil(bound / float(costs[0]) - 1e-6) * float(costs[0])
    return bound


def _with_bound(status: str, objective: float, bound: float, lp_bound: float, costs: np.ndarray) -> tuple[str, float]:
    """``(status, bound)`` of a minimum-cost result given the LP bound too: the better of the
    two bounds, and ``optimal`` once the cover's cost meets it."""
    bound = max(bound, _rounded_bound(lp_bound, costs))
    if objective <= bound + 1e-9:
        return "optimal", objective
    return status, bound


# --------------------------------------------------------------------------------------------
# CP-SAT model


def _solve_cp_sat(patterns, weights, costs, hint, *, need, max_views, clock: _Clock, num_workers,
                  seed, demand, group_needs=None, lower_bound=0.0):
    """Solve the reduced model; returns (chosen mask, status, objective, bound, timed_out).

    CP-SAT runs for what ``clock`` has left (at least 0.05 s), counted after the model is
    built: building it in Python takes about a second for 10^4 constraints. A deterministic
    clock interleaves its workers and stops it by deterministic time.
    ``lower_bound`` is a proven bound on a minimum cover's cost: under equal costs the model
    states it (so a cover meeting it is proven at once), and the result's bound is never below it.

    ``need=None`` means every column must be covered (the paper's ILP); ``group_needs``
    ``(group (U,), need (G,))`` replaces the one ``need`` by one constraint per group;
    column ``u`` is covered by ``demand[u]`` of its views.
    """
    from ortools.sat.python import cp_model

    n_views, n_cols = patterns.shape
    int_costs = _integer_costs(costs)
    cost_unit = float(costs.max()) / _COST_SCALE if costs.size else 1.0
    unit_costs = bool(np.all(costs == costs[0]))

    model = cp_model.CpModel()
    x = [model.NewBoolVar(f"x{v}") for v in range(n_views)]
    csc = sp.csc_matrix(patterns)
    col_views = [csc.indices[csc.indptr[u]:csc.indptr[u + 1]] for u in range(n_cols)]
    if need is None and max_views is None:
        for u, views in enumerate(col_views):
            if demand[u] == 1:
                model.AddBoolOr([x[v] for v in views])
            else:
                model.Add(sum(x[v] for v in views) >= int(demand[u]))
    else:
        y = [model.NewBoolVar(f"y{u}") for u in range(n_cols)]
        for u, views in enumerate(col_views):
            if demand[u] == 1:
                model.AddBoolOr([x[v] for v in views] + [y[u].Not()])  # y_u -> some view sees u
            else:  # y_u -> demand[u] of its views are chosen
                model.Add(sum(x[v] for v in views) >= int(demand[u])).OnlyEnforceIf(y[u])
        covered = cp_model.LinearExpr.WeightedSum(y, [int(w) for w in weights])
        if max_views is None and group_needs is not None:
            group, group_need = group_needs
            for g, k in enumerate(group_need):
                cols = np.flatnonzero(group == g)
                if k > 0:
                    model.Add(cp_model.LinearExpr.WeightedSum([y[u] for u in cols],
                                                              [int(weights[u]) for u in cols]) >= int(k))
        elif max_views is None:
            model.Add(covered >= int(need))
        else:
            model.Add(sum(x) <= int(max_views))
    total_cost = cp_model.LinearExpr.WeightedSum(x, [int(c) for c in int_costs])
    if max_views is None:
        if unit_costs and lower_bound > 0:
            model.Add(total_cost >= math.ceil(lower_bound / float(costs[0]) - 1e-6))
        model.Minimize(total_cost)
    else:
        # Lexicographic: coverage first, then cost (a cost sum never outweighs one voxel).
        big = int(int_costs.sum()) + 1
        model.Maximize(covered * big - total_cost)
    for v in range(n_views):
        model.AddHint(x[v], bool(hint[v]))

    solver = cp_model.CpSolver()
    seconds = max(0.05, clock.left())
    if clock.deterministic:
        solver.parameters.max_deterministic_time = seconds
        seconds *= _DETERMINISTIC_GUARD
    solver.parameters.max_time_in_seconds = seconds
    solver.parameters.num_workers = int(num_workers)
    solver.parameters.random_seed = int(seed)
    solver.parameters.interleave_search = clock.deterministic
    code = solver.Solve(model)
    if code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        chosen = np.array([solver.BooleanValue(xv) for xv in x], dtype=bool)
        status = "optimal" if code == cp_model.OPTIMAL else "feasible"
        raw_bound = solver.BestObjectiveBound()
    elif code == cp_model.UNKNOWN:
        chosen, status = hint.copy(), "greedy"
        raw_bound = None
    else:
        raise SolverError(f"CP-SAT returned {solver.StatusName(code)} on the set cover")
    if max_views is None:
        objective = float(costs[chosen].sum())
        if raw_bound is None:
            bound = 0.0
        elif unit_costs:
            bound = math.ceil(raw_bound - 1e-9) * float(costs[0]) / int(int_costs[0])
        else:
            bound = raw_bound * cost_unit
        if status == "optimal":
            bound = objective
        status, bound = _with_bound(status, objective, bound, lower_bound, costs)
    else:
        objective = float(_weight_covered(patterns, weights, chosen, demand))
        if raw_bound is None:
            bound = float(weights.sum())
        else:
            big = int(int_costs.sum()) + 1
            bound = float(math.floor((raw_bound + big - 1) / big))  # undo the cost tie-break
        bound = objective if status == "optimal" else max(bound, objective)
    return chosen, status, objective, bound, status != "optimal"


# --------------------------------------------------------------------------------------------
# Local search


def _local_search(patterns, weights, costs, chosen, demand, group, group_target, *, clock: _Clock,
                  seed: int, floor: float = 0.0) -> np.ndarray:
    """A cheaper cover than ``chosen`` if one is found within ``clock`` (deterministic: within
    ``_DETERMINISTIC_MOVES`` moves); it stops at a cover costing ``floor`` or less (a proven
    lower bound: none is cheaper).

    Each move takes a few views out of the cover (a random one and those sharing the most
    columns with it), puts views back greedily (:func:`_fill`, most still-needed weight per
    cost) until every group reaches its target again, then drops the views the targets no
    longer need in random order (:func:`_prune`); the move is kept when the cover costs no more
    than before. ``group_target`` (G,) is the weight each group's satisfied columns (seen by
    ``demand`` chosen views) must reach.
    """
    patterns = np.asarray(patterns, dtype=bool)
    dense = patterns.astype(np.float32)
    group, target = _targets(weights, 0, (group, group_target))
    rng = np.random.default_rng(seed)
    best = np.asarray(chosen, dtype=bool).copy()
    best_count = patterns[best].sum(axis=0).astype(np.int64)
    if np.any(_satisfied_weight(best_count, demand, weights, group, len(target)) < target):
        return best  # not a cover of the targets: nothing to improve
    best_cost = float(costs[best].sum())
    stall = moves = 0

    def more_time() -> bool:
        return moves < _DETERMINISTIC_MOVES if clock.deterministic else clock.left() > 0

    while more_time() and best.sum() > 1 and stall < _SEARCH_STALL and best_cost > floor + 1e-9:
        stall += 1
        moves += 1
        mask, count = best.copy(), best_count.copy()
        members = np.flatnonzero(mask)
        pivot = rng.choice(members)
        overlap = dense[members] @ dense[pivot]
        out = members[np.argsort(-overlap, kind="stable")[:rng.integers(*_SEARCH_MOVE, endpoint=True)]]
        mask[out] = False
        count -= patterns[out].sum(axis=0)
        if not _fill(patterns, dense, weights, costs, demand, group, target, mask, count, budget=len(mask)):
            continue
        _prune(patterns, weights, demand, group, target, mask, count, rng.permutation(np.flatnonzero(mask)))
        if float(costs[mask].sum()) <= best_cost + 1e-9:
            if float(costs[mask].sum()) < best_cost - 1e-9:
                stall = 0
            best, best_count, best_cost = mask, count, float(costs[mask].sum())
    return best


# --------------------------------------------------------------------------------------------
# Reductions


def _merge_identical_columns(sub: sp.csc_matrix, keys: np.ndarray, *, enabled: bool,
                             weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense (V, U) patterns of the distinct voxel columns, (U,) their total weights (each input
    column weighs ``weights``, default 1: the merged counts) and their (K, U) keys: ``keys``
    (K, S) integers (a demand, a group) are part of a column's identity."""
    dense = sub.toarray().astype(bool)
    keys = np.asarray(keys, dtype=np.int64).reshape(-1, dense.shape[1])
    weights = np.ones(dense.shape[1], dtype=np.int64) if weights is None else np.asarray(weights, dtype=np.int64)
    if not enabled:
        return dense, weights, keys
    packed = np.packbits(dense, axis=0)  # (ceil(V/8), S) bytes: one key per column
    packed = np.vstack([packed] + [k.astype(">i8").view(np.uint8).reshape(-1, 8).T for k in keys])
    _, first, inverse = np.unique(packed.T, axis=0, return_index=True, return_inverse=True)
    totals = np.bincount(inverse.ravel(), weights, minlength=len(first)).astype(np.int64)
    order = np.argsort(first)
    picked = first[order]
    return dense[:, picked], totals[order], keys[:, picked]


def _undominated_views(patterns: np.ndarray, costs: np.ndarray, *, enabled: bool) -> np.ndarray:
    """Indices of views not dominated by another (superset of voxels at no higher cost)."""
    n_views = patterns.shape[0]
    if not enabled or n_views < 2:
        return np.arange(n_views)
    p = patterns.astype(np.float32)
    inter = p @ p.T  # (V, V) shared voxel-group counts (unweighted suffices for subsets)
    size = p.sum(axis=1)
    subset = inter >= size[:, None] - 0.5  # subset[a, b]: a's groups are all in b's
    cheaper = costs[None, :] <= costs[:, None]  # b costs no more than a
    strictly = (size[None, :] > size[:, None] + 0.5) | (costs[None, :] < costs[:, None])
    earlier = np.arange(n_views)[None, :] < np.arange(n_views)[:, None]
    dominated = subset & cheaper & (strictly | earlier)  # ties: keep the lower index
    np.fill_diagonal(dominated, False)
    empty = size < 0.5
    return np.flatnonzero(~(dominated.any(axis=1) | empty))


def _unimplied_columns(patterns: np.ndarray, demand: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Columns of a full cover whose constraint is not implied by another column's.

    Covering column ``u`` (``demand[u]`` of its views) covers ``w`` whenever the views of ``u``
    are a subset of those of ``w`` and ``demand[u] >= demand[w]``; then ``w``'s constraint is
    redundant. Columns with the same views and demand are merged here, so either the subset is
    strict or ``u`` asks for more.
    """
    p = patterns.astype(np.float32)  # (V, U)
    size = p.sum(axis=0)
    demand = np.asarray(demand, dtype=np.int64)
    n_cols = p.shape[1]
    implied = np.zeros(n_cols, dtype=bool)
    for lo in range(0, n_cols, chunk):
        block = p[:, lo:lo + chunk]
        d_u, size_u = demand[lo:lo + chunk, None], size[lo:lo + chunk, None]
        inter = block.T @ p  # (chunk, U): |views(u) & views(w)|
        subset = inter >= size_u - 0.5  # views(u) within views(w)
        sub = subset & (d_u >= demand[None, :]) & ((size[None, :] > size_u + 0.5) | (d_u > demand[None, :]))
        implied |= sub.any(axis=0)
    return np.flatnonzero(~implied)


# --------------------------------------------------------------------------------------------
# Helpers


def _as_bool_csr(visibility) -> sp.csr_matrix:
    if sp.issparse(visibility):
        matrix = sp.csr_matrix(visibility, dtype=bool)
    else:
        arr = np.asarray(visibility)
        if arr.ndim != 2:
            raise ValueError(f"visibility must be a 2-D (V, S) matrix, got shape {arr.shape}")
        matrix = sp.csr_matrix(arr.astype(bool))
    if matrix.ndim != 2 or matrix.shape[0] == 0:
        raise ValueError(f"visibility must have at least one view (row), got shape {matrix.shape}")
    matrix.eliminate_zeros()
    return matrix


def _indices(values: Sequence[int], n: int, name: str) -> np.ndarray:
    idx = np.asarray(list(values), dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"{name} holds a view index outside [0, {n}): {idx.tolist()}")
    return np.unique(idx)


def _costs(costs, n_views: int) -> np.ndarray:
    if costs is None:
        return np.ones(n_views, dtype=np.float64)
    arr = np.asarray(costs, dtype=np.float64).reshape(-1)
    if arr.shape != (n_views,):
        raise ValueError(f"costs must have one entry per view ({n_views}), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError("costs must be finite and > 0")
    return arr


def _integer_costs(costs: np.ndarray) -> np.ndarray:
    if costs.size == 0:
        return np.zeros(0, dtype=np.int64)
    if np.all(costs == costs[0]):
        return np.ones(costs.size, dtype=np.int64)
    return np.maximum(1, np.rint(costs / costs.max() * _COST_SCALE)).astype(np.int64)


def _count(matrix: sp.csr_matrix, rows: np.ndarray, n_voxels: int) -> np.ndarray:
    """(S,) int64 number of the ``rows`` views that see each voxel."""
    if not len(rows):
        return np.zeros(n_voxels, dtype=np.int64)
    return np.bincount(matrix[np.asarray(rows, dtype=np.int64)].indices, minlength=n_voxels).astype(np.int64)


def _groups(groups, group_targets, n_voxels: int, max_views) -> np.ndarray | None:
    """(S,) int64 voxel groups checked against ``group_targets``; None without groups."""
    if groups is None and group_targets is None:
        return None
    if groups is None or group_targets is None:
        raise ValueError("groups and group_targets must be given together")
    if max_views is not None:
        raise ValueError("group_targets cannot be combined with max_views")
    group_of = np.asarray(groups).reshape(-1)
    targets = np.asarray(list(group_targets), dtype=np.float64)
    if group_of.shape != (n_voxels,) or not np.issubdtype(group_of.dtype, np.integer):
        raise ValueError(f"groups must hold one integer per voxel ({n_voxels}), got shape {group_of.shape}")
    if group_of.size and (group_of.min() < 0 or group_of.max() >= len(targets)):
        raise ValueError(f"groups must lie in [0, {len(targets)}) (one per group target)")
    if not np.all((targets > 0) & (targets <= 1)):
        raise ValueError(f"group_targets must lie in (0, 1], got {targets.tolist()}")
    return group_of.astype(np.int64)


def _satisfied(patterns: np.ndarray, chosen: np.ndarray, demand: np.ndarray) -> np.ndarray:
    """(U,) columns seen by at least ``demand`` of the ``chosen`` views."""
    if not chosen.any():
        return np.zeros(patterns.shape[1], dtype=bool)
    return patterns[chosen].sum(axis=0) >= demand


def _gains(dense: np.ndarray, weights: np.ndarray, live: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """(V,) weight of the ``live`` columns each view sees, each column's weight shared among
    the ``missing`` views it still needs; ``dense`` is the (V, U) float32 patterns. Where every
    column misses one view the gains are exact integers while the total weight stays below
    2**24 (float32's integers); beyond that the products are taken in float64."""
    w = np.where(live, weights / np.maximum(missing, 1), 0.0)
    if float(w.sum()) < 2 ** 24:
        return np.rint(dense @ w.astype(np.float32) * 64) / 64
    return np.rint(dense.astype(np.float64) @ w * 64) / 64


def _weight_covered(patterns: np.ndarray, weights: np.ndarray, chosen: np.ndarray,
                    demand: np.ndarray) -> int:
    return int(weights[_satisfied(patterns, chosen, demand)].sum())


def _result(status, objective, bound, views, covered, n_coverable, uncoverable, n_voxels,
            n_constraints, n_variables, start, timed_out) -> CoverResult:
    fraction = float(covered.sum()) / n_coverable if n_coverable else 1.0
    return CoverResult(
        status=status,
        objective=float(objective),
        bound=float(bound),
        views=tuple(views),
        covered_fraction=fraction,
        uncoverable=int(uncoverable),
        n_voxels=int(n_voxels),
        n_constraints=int(n_constraints),
        n_variables=int(n_variables),
        seconds=time.perf_counter() - start,
        timed_out=bool(timed_out),
    )
