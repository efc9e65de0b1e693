"""Set-cover variants measured against the equal-coverage oracle on the planning benchmark's cases.

Where do TPVP's extra views go, and which change of the set cover saves them? This script runs the
benchmark's 72 cases (`tpvp bench`: the shared pairs, rotations 0/45, three initial views, both
view spaces) once up to the set cover -- the initial scan, the prior-guided next-best view, the
registration and inflation of profile ``fine`` -- and keeps per case the approximation, its
visibility matrix, the true plant's visibility (the simulated scanner's) and the plan ``fine``
made. Each variant then chooses views from the same cases; every choice is scored on the true
plant, and the equal-coverage oracle (the set cover on the true visibility reaching the same
coverage from the same initial view) gives the per-case ratio the benchmark reports.

    python scripts/cover_variants.py                       # every variant
    python scripts/cover_variants.py --variant fine --variant target_0.99
    python scripts/cover_variants.py --limit 3             # the first 3 cases per view space

The cases are cached under ``--cache`` (default bench-out/cover-cases, about 80 MB) and reused.
The column "choice s p50" is the median wall time of a variant's choice per case: the set cover
for a uniform target, the visibility and the set cover for a variant that re-casts its rays
(``grid_shifts_*``, ``voxels_unscaled``), nothing for ``fine`` (cached).
The variant ``fine`` reproduces the benchmark's ``tpvp`` row; ``closed_loop_*`` run the closed
loop of ``tpvp.cycle.closed_loop_cycle`` on the cached case with the simulated scanner.
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

from tpvp import nbv
from tpvp.bench import planning as bp
from tpvp.cycle import approximate, closed_loop_cycle, get_profile, plan_on_approximation, scaled
from tpvp.cycle.plan import _visibility
from tpvp.data.series import paper_pairs
from tpvp.inflation import inflate
from tpvp.metrics import PAPER_DETOUR_RADIUS, movement_cost
from tpvp.neighbours import Neighbours
from tpvp.setcover import solve_set_cover
from tpvp.path import route_through
from tpvp.sim.camera import Camera
from tpvp.sim.scanner import GROUND_TRUTH_VOXEL, TABLE_SIZE, GroundTruth, Scanner
from tpvp.viewspace import rotate_z


def _config(space_name: str, profile: str = "fine"):
    _, table = bp._view_space(space_name)
    return bp._with_table(get_profile(profile), table)


def build_cases(cache: Path, limit: int | None) -> list[dict]:
    """The benchmark's cases up to the set cover, cached one pickle per case."""
    cache.mkdir(parents=True, exist_ok=True)
    cases = []
    pairs = paper_pairs()
    for space_name in bp.VIEW_SPACES:
        space, table = bp._view_space(space_name)
        config = _config(space_name)
        runs = [(p, r, i) for p in pairs for r in bp.ROTATIONS_DEG for i in bp.PAPER_INITIAL_VIEWS.values()]
        for n, (pair, rot, init) in enumerate(runs[:limit] if limit else runs, start=1):
            path = cache / f"{space_name}_{n:02d}.pkl"
            if path.exists():
                cases.append(pickle.loads(path.read_bytes()))
                continue
            prior, current = rotate_z(pair.prior, rot), rotate_z(pair.current, rot)
            scanner = Scanner(GroundTruth.from_points(current, GROUND_TRUTH_VOXEL), table=table, table_size=TABLE_SIZE)
            truth = scanner.visibility(space).tocsr()
            obs0 = scanner.capture(space.get(init)).points
            second = nbv.prior_guided(prior, obs0, space, [init]).view_id
            obs = np.vstack([obs0, scanner.capture(space.get(second)).points])
            approx = approximate(prior, obs, config)
            growth = inflate(approx.registration.warped, obs, config=scaled(config, approx.plant_scale).inflation).points
            plan = plan_on_approximation(approx, space, visited=[init, second], config=config)
            vis = _visibility(approx.points, space, config.visibility, Camera(), approx.plant_scale)
            case = dict(space=space_name, pair=pair.label, kind=pair.label.split("/")[0], rotation=rot, init=init,
                        visited=[space.index(init), space.index(second)], prior=prior, observation=obs,
                        warped=approx.registration.warped, growth=growth, scale=approx.plant_scale,
                        centers=vis.centers, voxel=vis.voxel_size, approx=vis.matrix.tocsr(), truth=truth,
                        truth_points=scanner.ground_truth.centers, fine_views=[space.index(v.id) for v in plan.views])
            path.write_bytes(pickle.dumps(case))
            cases.append(case)
            print(f"cached {space_name} {n}/{len(runs)} {pair.label} rot {rot:g} init {init}", file=sys.stderr)
    return cases


# --------------------------------------------------------------------------------------------
# Scoring


def true_coverage(case: dict, views) -> float:
    """% of the space-visible true voxels seen by the visited views and ``views``."""
    truth = case["truth"]
    visible = np.asarray(truth.sum(0)).ravel() > 0
    seen = np.asarray(truth[list(case["visited"]) + list(views)].sum(0)).ravel() > 0
    return 100.0 * seen[visible].sum() / visible.sum()


def oracle_equal_views(case: dict, coverage: float) -> int:
    cover = solve_set_cover(case["truth"], visited=case["visited"][:1], target_coverage=min(1.0, coverage / 100.0),
                            time_limit_s=10.0, num_workers=8)
    return 1 + len(cover.views)


def movement(case: dict, views, *, ordered: bool) -> float:
    """Movement from the initial view through the visited views and ``views``: in the given order
    (a closed loop's capture order) or, for a set cover's views, along the planner's path from the
    last visited view (as the benchmark does)."""
    space, _ = bp._view_space(case["space"])
    views = list(views)
    if not ordered and views:
        _, ordered = route_through([space[i] for i in views], start=space[case["visited"][-1]],
                                   config=_config(case["space"]).path, center=space.center)
        views = [space.index(v.id) for v in ordered]
    positions = space.positions[list(case["visited"]) + views]
    return movement_cost(positions, metric="sphere", center=space.center, radius=PAPER_DETOUR_RADIUS)


# --------------------------------------------------------------------------------------------
# Variants: case -> view indices chosen after the visited ones (in capture order)


def _categories(case: dict) -> np.ndarray:
    """Per approximation surface voxel: bit 1 aligned prior, 2 observation, 4 growth candidate."""
    voxel = case["voxel"]

    def codes(points):
        k = np.floor(points / voxel).astype(np.int64)
        return (k[:, 0] * 1_000_003 + k[:, 1]) * 1_000_003 + k[:, 2]

    own = codes(case["centers"] - 0.25 * voxel)
    out = np.zeros(len(own), dtype=np.int64)
    for bit, key in ((1, "warped"), (2, "observation"), (4, "growth")):
        if len(case[key]):
            out |= bit * np.isin(own, np.unique(codes(case[key])))
    return out


def weighted_cover(matrix, visited, weights, target: float, *, view_gain: float | None = None,
                   floor: float = 0.0) -> list[int]:
    """Fewest views whose seen voxel weight (the visited views' included) reaches ``target`` of the
    coverable weight; with ``view_gain``: minimise views + uncovered weight / (view_gain x total),
    covering at least ``floor`` (a view is worth taking when it adds ``view_gain`` of the surface)."""
    from ortools.sat.python import cp_model

    matrix = matrix.tocsr().astype(bool)
    weights = np.asarray(weights, dtype=np.float64)
    seen = np.asarray(matrix[list(visited)].sum(0)).ravel() > 0
    coverable = np.asarray(matrix.sum(0)).ravel() > 0
    total = weights[coverable].sum()
    need = (floor if view_gain is not None else target) * total - weights[seen].sum()
    if view_gain is None and need <= 0:
        return []
    allowed = np.setdiff1d(np.arange(matrix.shape[0]), visited)
    open_ = coverable & ~seen & (weights > 0)
    sub = matrix[allowed][:, np.flatnonzero(open_)].tocsc()
    merged: dict[tuple, float] = {}
    for j, w in enumerate(weights[open_]):
        key = tuple(sub.indices[sub.indptr[j]:sub.indptr[j + 1]])
        merged[key] = merged.get(key, 0.0) + w
    unit = (view_gain * total) if view_gain is not None else float(np.median(weights[open_])) / 1000.0
    scale = 1000 if view_gain is not None else 1
    model = cp_model.CpModel()
    x = [model.NewBoolVar("") for _ in allowed]
    ys, ws = [], []
    for key, w in merged.items():
        y = model.NewBoolVar("")
        model.AddBoolOr([x[i] for i in key] + [y.Not()])
        ys.append(y)
        ws.append(int(round(w / unit * scale)))
    covered = cp_model.LinearExpr.WeightedSum(ys, ws)
    if need > 0:
        model.Add(covered >= int(math.ceil(need / unit * scale - 1e-6)))
    model.Minimize(scale * sum(x) - covered if view_gain is not None else sum(x))
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = 10.0
    solver.parameters.num_workers = 8
    solver.Solve(model)
    return [int(allowed[i]) for i in range(len(allowed)) if solver.BooleanValue(x[i])]


def _uniform(target: float) -> Callable[[dict], list[int]]:
    return lambda c: list(solve_set_cover(c["approx"], visited=c["visited"], target_coverage=target,
                                          time_limit_s=10.0, num_workers=8).views)


def _weighted(weight: Callable[[dict], np.ndarray], target: float = 0.995) -> Callable[[dict], list[int]]:
    return lambda c: weighted_cover(c["approx"], c["visited"], weight(c), target)


def _scan_distance(c: dict) -> np.ndarray:
    return Neighbours(c["observation"]).query(c["centers"])[0] / c["scale"]


def _revisibility(points: Callable[[dict], np.ndarray], scale: Callable[[dict], float],
                  target: float = 0.995, grid_shifts: int = 1) -> Callable[[dict], list[int]]:
    """The set cover of profile fine (or another target) on another approximation, voxel scale
    or number of shifted voxel grids (``grid_shifts``)."""
    def choose(c):
        space, _ = bp._view_space(c["space"])
        cfg = _config(c["space"]).visibility.model_copy(update={"grid_shifts": grid_shifts})
        vis = _visibility(points(c), space, cfg, Camera(), scale(c))
        return list(solve_set_cover(vis.matrix, visited=c["visited"], target_coverage=target,
                                    time_limit_s=10.0, num_workers=8).views)
    return choose


def _closed_loop(fraction: float, target: float, grid_shifts: int = 1) -> Callable[[dict], list[int]]:
    def choose(c):
        space, _ = bp._view_space(c["space"])
        config = _config(c["space"], "closed_loop")
        config = config.model_copy(update={"replan_fraction": fraction, "setcover": config.setcover.model_copy(
            update={"target_coverage": target}), "visibility": config.visibility.model_copy(
            update={"grid_shifts": grid_shifts})})
        truth = c["truth"]

        def capture(view):
            return c["truth_points"][truth[space.index(view.id)].indices]

        loop = closed_loop_cycle(c["prior"], c["observation"], space, capture,
                                 visited=[space[i].id for i in c["visited"]], config=config)
        return [space.index(v) for v in loop.captured]
    return choose


def _approximation(c: dict) -> np.ndarray:
    return np.vstack([c["warped"], c["observation"], c["growth"]])


def _truth_as_approximation(c: dict) -> np.ndarray:
    return np.vstack([c["truth_points"], c["observation"]])


VARIANTS: dict[str, tuple[str, Callable[[dict], list[int]]]] = {
    "fine": ("profile fine as planned (99.5 % of the approximation's voxels)", lambda c: list(c["fine_views"])),
    "target_0.99": ("uniform target 99 %", _uniform(0.99)),
    "target_0.98": ("uniform target 98 %", _uniform(0.98)),
    "target_0.993": ("uniform target 99.3 %", _uniform(0.993)),
    "target_0.994": ("uniform target 99.4 %", _uniform(0.994)),
    "view_gain_0.002": ("a view must add 0.2 % of the surface (penalty objective, floor 98 %)",
                        lambda c: weighted_cover(c["approx"], c["visited"], np.ones(c["approx"].shape[1]), 0.0,
                                                 view_gain=0.002, floor=0.98)),
    "weight_growth_0.5": ("growth-candidate-only voxels weigh 0.5",
                          _weighted(lambda c: np.where(_categories(c) == 4, 0.5, 1.0))),
    "weight_far_from_scan_0.3": ("voxels 3 mm x s or more from the scan weigh 0.3",
                                 _weighted(lambda c: np.where(_scan_distance(c) >= 0.003, 0.3, 1.0))),
    "weight_multiplicity": ("weight = views seeing the voxel / 8, clipped to [0.5, 1]",
                            _weighted(lambda c: np.clip(np.asarray(c["approx"].sum(0)).ravel() / 8.0, 0.5, 1.0))),
    "scan_voxels_seen": ("voxels holding a scanned point count as seen",
                         lambda c: _seen_extra(c, (_categories(c) & 2) > 0)),
    "voxels_unscaled": ("surface voxels 2 mm whatever the plant scale", _revisibility(_approximation, lambda c: 1.0)),
    "truth_as_approximation": ("bound: the true plant as the approximation, its own 2 mm grid",
                               _revisibility(_truth_as_approximation, lambda c: 1.0)),
    "truth_as_approximation_grid_0.97": ("bound: the true plant on a 1.94 mm grid",
                                         _revisibility(_truth_as_approximation, lambda c: 0.97)),
    "truth_as_approximation_grid_0.97_0.99": ("bound: the true plant on a 1.94 mm grid, target 99 %",
                                              _revisibility(_truth_as_approximation, lambda c: 0.97, 0.99)),
    **{f"grid_shifts_{k}_{t}": (f"surface voxels of {k} grids shifted by half a voxel, target {100 * t:g} % "
                                "of all of them", _revisibility(_approximation, lambda c: c["scale"], t, k))
       for k in (2, 4) for t in (0.99, 0.993, 0.994, 0.995)},
    "closed_loop_0.5_0.99": ("closed loop: capture half of each plan, plan again; 99 % per plan (profile closed_loop)",
                             _closed_loop(0.5, 0.99)),
    "closed_loop_0.67_0.99": ("closed loop: capture two thirds of each plan; 99 % per plan", _closed_loop(0.67, 0.99)),
    "closed_loop_0.5_0.99_grid_shifts_4": ("closed loop: capture half of each plan; 99 % per plan of 4 shifted grids",
                                           _closed_loop(0.5, 0.99, 4)),
    "closed_loop_0.5_0.995": ("closed loop: capture half of each plan; 99.5 % per plan", _closed_loop(0.5, 0.995)),
}


def _seen_extra(c: dict, extra: np.ndarray) -> list[int]:
    """Uniform 99.5 % with ``extra`` voxels counted as seen (a virtual visited view)."""
    matrix = sp.vstack([c["approx"].astype(bool), sp.csr_matrix(extra[None, :])]).tocsr()
    n = c["approx"].shape[0]
    cover = solve_set_cover(matrix, visited=list(c["visited"]) + [n], target_coverage=0.995,
                            time_limit_s=10.0, num_workers=8)
    return [v for v in cover.views if v < n]


def run_variant(name: str, cases: list[dict]) -> list[str]:
    rows, t0 = [], time.perf_counter()
    for c in cases:
        t = time.perf_counter()
        views = VARIANTS[name][1](c)
        seconds = time.perf_counter() - t
        cov = true_coverage(c, views)
        n = len(c["visited"]) + len(views)
        rows.append((c["space"], c["kind"], n, cov, n / oracle_equal_views(c, cov),
                     movement(c, views, ordered=name.startswith("closed_loop")), seconds))
    lines = []
    for space in bp.VIEW_SPACES:
        mine = [r for r in rows if r[0] == space]
        if not mine:
            continue
        by_kind = " ".join(f"{k} {np.mean([r[4] for r in mine if r[1] == k]):.3f}" for k in sorted({r[1] for r in mine}))
        lines.append(f"| {name} | {space} | {np.mean([r[2] for r in mine]):.2f} | {np.mean([r[3] for r in mine]):.2f} | "
                     f"{min(r[3] for r in mine):.2f} | {np.mean([r[4] for r in mine]):.3f} | {by_kind} | "
                     f"{np.mean([r[5] for r in mine]):.2f} | {np.median([r[6] for r in mine]):.2f} |")
    print(f"{name}: {len(cases)} cases in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=Path("bench-out/cover-cases"))
    parser.add_argument("--variant", action="append", choices=sorted(VARIANTS), default=None)
    parser.add_argument("--limit", type=int, default=None, help="first N cases per view space")
    args = parser.parse_args(argv)
    cases = build_cases(args.cache, args.limit)
    print("| variant | view space | views | coverage % | min coverage % | views / oracle_equal | by plant | movement m "
          "| choice s p50 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.variant or list(VARIANTS):
        for line in run_variant(name, cases):
            print(line, flush=True)
    for name in args.variant or list(VARIANTS):
        print(f"- `{name}`: {VARIANTS[name][0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
