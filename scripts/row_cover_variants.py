"""Set-cover variants of the crop-row plan, scored on the true plants of the row benchmark's rows.

Which per-plant target, redundancy or second plan lifts the mean per-plant coverage of a row over
99 % on every candidate sample, and at how many views? This script builds the row benchmark's
case (`tpvp bench rows`: the shared tomato and maize pairs in turn, the default spacing, 1000
candidates from Poisson-disk seed S, one initial view per plant and the row's next-best view) for
each seed, runs the row plan once up to the set cover (split, registration, inflation, the joint
visibility of profile ``fine``) and keeps its visibility, each surface voxel's plant and the true
row's visibility (the simulated scanner's). Each variant then chooses the views:

- ``target_T``: the set cover with every plant to ``T`` (``target_0.998`` is the row's default);
- ``redundancy_2_T``: every voxel seen by two chosen views where two can see it, each plant to ``T``;
- ``replan_T1_T2``: the row planned at ``T1``, its views captured, then planned again from every
  scan (every captured view visited, :data:`tpvp.rows.REPLAN_OVERRIDES`) at ``T2`` and the new
  views captured (two full row plans; not cached).

Every choice is scored as the benchmark scores it: per plant, the fraction of its true voxels
that some candidate sees which the initial views and the chosen ones see.

    python scripts/row_cover_variants.py                          # 3 plants, seeds 0-3, every variant
    python scripts/row_cover_variants.py --plants 5 --seed 0 --variant target_1.0

The cases are cached under ``--cache`` (default bench-out/row-cover-cases) and reused. The set
covers run CP-SAT for at most ``--time-limit`` seconds (default 6, about what the row's 10 s
budget leaves it); CP-SAT's parallel workers may return another cover of the same size from run
to run, so a variant's coverage moves by a few hundredths of a point between runs.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

from tpvp.bench.rows import _plant_coverage, _row_config, row_case
from tpvp.data.series import paper_pairs
from tpvp.cycle import get_profile
from tpvp.rows import REPLAN_OVERRIDES, nearest_plant, plan_row
from tpvp.setcover import solve_set_cover
from tpvp.visibility import compute_visibility

VARIANTS = ("target_0.998", "target_0.999", "target_1.0", "redundancy_2_0.99", "replan_0.99_0.998",
            "replan_0.995_0.998")


def _pairs():
    every = paper_pairs()
    return [p for pair in zip(every[:3], every[3:]) for p in pair]  # tomato and maize in turn, as the benchmark


def _row(n_plants: int, seed: int):
    """The benchmark's row case: ``(plants, space, scanner, visited, observation, true visibility, owner)``."""
    plants, truths, space, scanner, visited, observation = row_case(_pairs(), n_plants, seed=seed)
    truth = scanner.visibility(space)
    owner, _ = nearest_plant(truths, scanner.ground_truth.centers)
    return plants, space, scanner, visited, observation, truth, owner


def cached_case(n_plants: int, seed: int, cache: Path) -> dict:
    """The row's approximation visibility and each voxel's plant, the true row's visibility."""
    path = cache / f"row_{n_plants}_seed_{seed}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    plants, space, _, visited, observation, truth, owner = _row(n_plants, seed)
    config = _row_config(get_profile("fine"), None)
    plan = plan_row(plants, observation, space, visited=visited, config=config)
    # the plan's own visibility, recomputed as plan_row computes it
    union = np.vstack(list(plan.approximations.values()))
    fine = min(plan.plant_scale.values())
    vis = compute_visibility(union, space, voxel_size=config.planner.visibility.voxel_size * fine,
                             min_view_clearance=config.planner.visibility.min_view_clearance * fine)
    groups, _ = nearest_plant(list(plan.approximations.values()), vis.centers, union)
    case = {"plants": n_plants, "seed": seed, "space": space, "visited": visited, "visibility": vis.matrix.tocsr(),
            "groups": groups, "truth": truth, "owner": owner}
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(case))
    return case


def _cover(case: dict, target: float, redundancy: int, time_limit: float) -> list[str]:
    space = case["space"]
    cover = solve_set_cover(case["visibility"], visited=space.indices(case["visited"]), groups=case["groups"],
                            group_targets=[target] * case["plants"], redundancy=redundancy,
                            time_limit_s=time_limit, num_workers=8)
    return [space[i].id for i in cover.views]


def _replan(n_plants: int, seed: int, first: float, second: float) -> list[str]:
    plants, space, scanner, visited, observation, _, _ = _row(n_plants, seed)
    config = get_profile("fine")
    views = list(plan_row(plants, observation, space, visited=visited, config=_row_config(config, first)).view_ids)
    scans = [observation] + [scanner.capture(space.get(v)).points for v in views]
    again = plan_row(plants, np.vstack(scans), space, visited=visited + views, current_view=(views or visited)[-1],
                     config=_row_config(config.model_copy(update=REPLAN_OVERRIDES), second))
    seen = set(visited + views)
    return views + [v for v in again.view_ids if v not in seen]


def run_variant(name: str, case: dict, time_limit: float) -> list[str]:
    kind, *numbers = name.split("_")
    if kind == "target":
        return _cover(case, float(numbers[0]), 1, time_limit)
    if kind == "redundancy":
        return _cover(case, float(numbers[1]), int(numbers[0]), time_limit)
    if kind == "replan":
        return _replan(case["plants"], case["seed"], float(numbers[0]), float(numbers[1]))
    raise ValueError(f"unknown variant {name!r}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--plants", type=int, default=3, help="plants in the row (default 3)")
    parser.add_argument("--seed", type=int, action="append", help="candidate seeds (default 0 1 2 3)")
    parser.add_argument("--variant", action="append", choices=VARIANTS, help="variants (default all)")
    parser.add_argument("--time-limit", type=float, default=6.0, help="CP-SAT seconds per cover (default 6)")
    parser.add_argument("--cache", type=Path, default=Path("bench-out/row-cover-cases"))
    args = parser.parse_args(argv)
    seeds, variants = args.seed or [0, 1, 2, 3], args.variant or list(VARIANTS)
    print("| variant | seed | views | coverage mean % | lowest plant % | per plant % | seconds |")
    print("|---|---|---|---|---|---|---|")
    for seed in seeds:
        case = cached_case(args.plants, seed, args.cache)
        for name in variants:
            t = time.perf_counter()
            views = run_variant(name, case, args.time_limit)
            rows = case["space"].indices(case["visited"] + views)
            coverage = 100.0 * np.array(_plant_coverage(case["truth"], case["owner"], rows, case["plants"]))
            print(f"| {name} | {seed} | {len(views)} | {coverage.mean():.2f} | {coverage.min():.2f} | "
                  f"{' '.join(f'{c:.2f}' for c in coverage)} | {time.perf_counter() - t:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
