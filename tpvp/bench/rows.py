"""``tpvp bench rows``: crop rows of real plants planned in one pass, against the alternatives.

Protocol. A row of ``N`` plants is built from real (prior, current) pairs, normalised as the
planning benchmark's (current plant's largest distance from its centroid 0.12 m): plant ``k``
stands at ``x = k * spacing``, its lowest current point at ``z = 0``; the default spacing
(:func:`row_spacing`) puts neighbours edge to edge with a 0.02 m gap: the largest over
neighbouring pairs of (one plant's largest x - the next one's smallest x, prior and current
together) + 0.02 m, i.e. about a plant's width (0.234 m for the shared series' rows of 3 and
5); the pairs are taken in turn from the shared tomato and maize series (the bundled sample
with ``--quick`` or when the shared data is absent). The candidates are
:func:`tpvp.rows.row_view_space`: ``n`` Poisson-disk positions (default 1000) in a box 0.8 m
across the row, from 0 to 0.5 m high, 0.12 m longer than the segment at each end, at least
0.05 m from every prior, each looking across the row at the nearest point of the row's centre
line between the priors' lowest and highest points. The noise-free simulated scanner sees the
union of the current plants (the neighbours occlude). The row observation is one initial view
per plant, the candidate nearest to (plant + (0, -0.3, 0.15) m), i.e. one side of the row, and
then one next-best view for the row (:func:`tpvp.rows.row_next_best_view` on the initial scans,
prior-guided over every plant's prior); every method starts from these views.

Methods, on the same cases:

- ``row``: :func:`tpvp.rows.plan_row` (profile ``fine``; ``--row-target`` sets its per-plant
  target, default the row's :data:`tpvp.rows.ROW_TARGET_COVERAGE`, 0.998);
- ``row_closed_loop``: the row in a closed loop (profile ``closed_loop``, its 0.99 per plant
  unless ``--row-target``): capture the first
  ``replan_after`` (half) of the row plan's views, plan the row again from every scan, until a
  plan is captured whole; its plan seconds are summed over the plans;
- ``row_replan`` (opt-in): the row plan captured whole, then the row planned once more from
  every scan with every captured view visited and inflation off (the scans now show what grew,
  and growth candidates around so much observed surface would ask for views behind it), and
  its new views captured; plan seconds and stages summed over the two plans;
- ``per_plant``: :func:`tpvp.cycle.plan_cycle` for each plant alone (its share of the same
  observation, the same candidates, neighbours unknown to it), executed plant after plant
  (``--plant-target`` sets its target, default the profile's 0.995);
- ``row_equal`` (opt-in, needs ``per_plant``): the row plan at the coverage the plants planned
  alone reached, a benchmark-only comparison like the planning benchmark's equal-coverage
  oracle: the row planned at each per-plant target of :data:`EQUAL_TARGETS` in turn, lowest
  first, until its measured coverage (mean and lowest plant) is at least ``per_plant``'s on the
  case; its figures are that plan's, ``target`` the target it took and ``plans`` how many it tried;
- ``nbv``: next-best views by information gain over the row with no prior, from the same
  views, as many more as the row plan captures;
- ``oracle``: the set cover on the true row (every plant's ground-truth voxels each fully
  covered) from the scanner's own visibility.

Coverage is measured per plant: the fraction of its ground-truth voxels that some candidate
sees which the captured views (initial + planned) see. Movement is the Euclidean length of the
visit sequence from the last visited view (the row's next-best view). ``plan_seconds`` is the
planner's wall time; ``cpu_seconds`` the CPU time of the method's call, every thread (CP-SAT's
workers) included, the nbv method's simulated captures too. :mod:`tpvp.bench.rows_report` writes
the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from tpvp.cycle import closed_loop, get_profile, plan_cycle
from tpvp.path import PathConfig, route_through
from tpvp.rows import (REPLAN_OVERRIDES, RowConfig, RowPlant, nearest_plant, plan_row, row_next_best_view,
                       row_view_space, split_observation)
from tpvp.setcover import solve_set_cover

METHODS = ("row", "row_closed_loop", "row_replan", "per_plant", "row_equal", "nbv", "oracle")
#: What runs without ``--methods``: the closed loop (3-4 row plans of up to 10 s each), the
#: re-plan (two row plans) and the equal-coverage search (up to one row plan per target) are
#: opt-in.
DEFAULT_METHODS = tuple(m for m in METHODS if m not in ("row_closed_loop", "row_replan", "row_equal"))
#: Per-plant targets ``row_equal`` tries, lowest first.
EQUAL_TARGETS = (0.985, 0.988, 0.99, 0.991, 0.992, 0.993, 0.994, 0.995, 0.996, 0.997, 0.998, 0.999, 1.0)
#: Gap between neighbouring plants' extents along the row in the default spacing, metres.
ROW_GAP = 0.02
#: The candidate box: width across the row and height range, metres; its extra length per end.
ROW_WIDTH, ROW_HEIGHT, ROW_MARGIN = 0.8, (0.0, 0.5), 0.12
#: Views keep this distance from every prior point, metres.
ROW_CLEARANCE = 0.05
#: Offset of each plant's initial view from the plant's position, metres.
INITIAL_OFFSET = np.array([0.0, -0.3, 0.15])


def row_spacing(pairs, n_plants: int, gap: float = ROW_GAP) -> float:
    """The default spacing of a row of ``n_plants`` made of ``pairs`` in turn, metres: the
    smallest at which every two neighbours' extents along x (prior and current) stay ``gap``
    apart; 0 for one plant."""
    clouds = [np.vstack([pairs[k % len(pairs)].prior, pairs[k % len(pairs)].current]) for k in range(n_plants)]
    reach = [float(clouds[k][:, 0].max() - clouds[k + 1][:, 0].min()) for k in range(n_plants - 1)]
    return max(reach) + gap if reach else 0.0


def row_case(pairs, n_plants: int, *, n_views: int = 1000, spacing: float | None = None, seed: int = 0):
    """``(plants, truth clouds, view space, scanner, visited view ids, observation)`` of a row
    of ``n_plants`` made of ``pairs`` taken in turn: the visited views are the initial views
    and the row's next-best view, the observation their scans. ``spacing`` default:
    :func:`row_spacing`."""
    from tpvp.sim.scanner import GroundTruth, Scanner

    if spacing is None:
        spacing = row_spacing(pairs, n_plants)
    if not (np.isfinite(spacing) and spacing >= 0):
        raise ValueError(f"spacing must be >= 0 metres, got {spacing!r}")
    priors, truths, positions = [], [], []
    for k in range(n_plants):
        pair = pairs[k % len(pairs)]
        shift = np.array([k * spacing, 0.0, -float(pair.current[:, 2].min())])
        priors.append(pair.prior + shift)
        truths.append(pair.current + shift)
        positions.append(np.array([k * spacing, 0.0, 0.0]))
    every = np.vstack(priors)
    space = row_view_space(np.array(positions), width=ROW_WIDTH, height=ROW_HEIGHT, margin=ROW_MARGIN,
                           aim_z=(float(every[:, 2].min()), float(every[:, 2].max())), n=n_views,
                           clearance=ROW_CLEARANCE, points=every, seed=seed)
    initial = [space.ids[int(np.argmin(np.linalg.norm(space.positions - (p + INITIAL_OFFSET), axis=1)))]
               for p in positions]
    scanner = Scanner(GroundTruth.from_points(np.vstack(truths)))
    observation = np.vstack([scanner.capture(space.get(i)).points for i in initial])
    plants = [RowPlant(f"{pairs[k % len(pairs)].label}#{k}", priors[k], positions[k]) for k in range(n_plants)]
    best = row_next_best_view(plants, observation, space, initial).view_id
    observation = np.vstack([observation, scanner.capture(space.get(best)).points])
    return plants, truths, space, scanner, initial + [best], observation


def run_case(pairs, n_plants: int, *, n_views: int = 1000, profile: str = "fine", methods=DEFAULT_METHODS,
             spacing: float | None = None, row_target: float | None = None,
             plant_target: float | None = None, seed: int = 0) -> dict:
    """One row through every method: ``{"plants": N, "methods": {method: figures}}``;
    ``seed``: the candidates' Poisson-disk sample;
    ``row_target``: the row plan's per-plant target (default the row's); ``plant_target``: the
    ``per_plant`` method's target (default the profile's)."""
    methods = list(methods)
    if "row_equal" in methods and ("per_plant" not in methods or methods.index("row_equal") < methods.index("per_plant")):
        raise ValueError("row_equal compares with per_plant: run per_plant before it")
    spacing = row_spacing(pairs, n_plants) if spacing is None else spacing
    plants, truths, space, scanner, initial, observation = row_case(pairs, n_plants, n_views=n_views,
                                                                    spacing=spacing, seed=seed)
    visibility = scanner.visibility(space)
    owner, _ = nearest_plant(truths, scanner.ground_truth.centers)
    config = get_profile(profile)
    alone = config if plant_target is None else config.model_copy(
        update={"setcover": config.setcover.model_copy(update={"target_coverage": plant_target})})
    out = {}
    for method in methods:
        t, cpu = time.perf_counter(), time.process_time()
        budget = out["row"]["views"] if "row" in out else 10  # nbv: as many views as the row plan
        extra: dict = {}
        if method == "row_equal":
            views, seconds, stages, extra = _row_equal(plants, space, initial, observation, config, visibility,
                                                       owner, out["per_plant"]["coverage"])
        else:
            views, seconds, stages = _METHODS[method](plants, space, scanner, initial, observation,
                                                      alone if method == "per_plant" else config,
                                                      visibility, owner, budget, row_target=row_target)
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        coverage = _plant_coverage(visibility, owner, space.indices(initial + views), len(plants))
        out[method] = {
            "coverage": [100.0 * c for c in coverage], "views": len(views),
            "movement": _movement(space, initial[-1:] + views), "plan_seconds": seconds,
            "wall_seconds": wall, "cpu_seconds": cpu, "stage_seconds": stages, **extra,
        }
    return {"plants": n_plants, "candidates": len(space), "spacing": spacing, "labels": [p.id for p in plants],
            "visited": initial, "methods": out}


def _row(plants, space, scanner, initial, observation, config, visibility, owner, budget, row_target=None):
    plan = plan_row(plants, observation, space, visited=initial, config=_row_config(config, row_target))
    return list(plan.view_ids), plan.stage_seconds["total"], plan.stage_seconds


def _row_config(planner, row_target: float | None) -> RowConfig:
    """The row plan's settings: ``planner``'s, each plant to ``row_target`` (None: the row's default)."""
    return RowConfig(planner=planner, **({} if row_target is None else {"target_coverage": row_target}))


def _row_equal(plants, space, initial, observation, config, visibility, owner, reference):
    """The row plan at the lowest target of :data:`EQUAL_TARGETS` whose measured per-plant
    coverage reaches ``reference`` (``per_plant``'s, %) in mean and lowest plant; the last
    target's plan when none does. Returns ``(views, seconds, stages, {"target", "plans"})``."""
    mean, low = float(np.mean(reference)), float(min(reference))
    for tried, target in enumerate(EQUAL_TARGETS, start=1):
        views, seconds, stages = _row(plants, space, None, initial, observation, config, visibility, owner,
                                      0, row_target=target)
        got = [100.0 * c for c in _plant_coverage(visibility, owner, space.indices(initial + views), len(plants))]
        if float(np.mean(got)) >= mean and min(got) >= low:
            break
    return views, seconds, stages, {"target": target, "plans": tried}


def _row_closed_loop(plants, space, scanner, initial, observation, config, visibility, owner, budget,
                     row_target=None):
    """The row planned in a closed loop (profile ``closed_loop``, whatever ``config``): capture the
    plan's first ``replan_after`` views, plan the row again from every scan, until a plan is
    captured whole (:func:`tpvp.cycle.closed_loop`); the plan seconds and stages are summed over
    the plans."""
    loop_config = RowConfig(planner=get_profile("closed_loop"), target_coverage=row_target)
    loop = closed_loop(
        lambda obs, visited: plan_row(plants, obs, space, visited=visited, current_view=visited[-1],
                                      config=loop_config),
        observation, lambda view: scanner.capture(view).points, visited=initial, max_plans=MAX_ROW_PLANS)
    stages = _summed_stages(plan.stage_seconds for plan in loop.plans)
    return list(loop.captured), stages.get("total", 0.0), stages


def _row_replan(plants, space, scanner, initial, observation, config, visibility, owner, budget,
                row_target=None):
    """The row plan captured whole, then one re-plan from every scan (every captured view
    visited, :data:`tpvp.rows.REPLAN_OVERRIDES`: inflation off) whose new views are captured too."""
    views, _, first = _row(plants, space, scanner, initial, observation, config, visibility, owner, budget,
                           row_target=row_target)
    scans = [observation] + [scanner.capture(space.get(v)).points for v in views]
    again = plan_row(plants, np.vstack(scans), space, visited=initial + views,
                     current_view=(views or initial)[-1],
                     config=_row_config(config.model_copy(update=REPLAN_OVERRIDES), row_target))
    seen = set(initial + views)
    views += [v for v in again.view_ids if v not in seen]
    stages = _summed_stages([first, again.stage_seconds])
    return views, stages["total"], stages


def _summed_stages(stage_seconds) -> dict:
    """Every stage's seconds summed over several plans' ``stage_seconds``."""
    out: dict = {}
    for stages in stage_seconds:
        for stage, value in stages.items():
            out[stage] = out.get(stage, 0.0) + value
    return out


#: Bound on the plans of one closed-loop row cycle (the last one is captured whole).
MAX_ROW_PLANS = 16


def _per_plant(plants, space, scanner, initial, observation, config, visibility, owner, budget, row_target=None):
    shares, _ = split_observation(observation, [p.prior for p in plants], RowConfig().split_distance)
    views, seconds, stages = [], 0.0, []
    current = initial[-1]
    # Euclidean moves, as the row plan's (the sphere detour is around one plant, not a row).
    config = config.model_copy(update={"path": config.path.model_copy(update={"metric": "euclidean"})})
    for plant, share in zip(plants, shares):
        plan = plan_cycle(plant.prior, share, space, visited=initial, current_view=current, config=config)
        views += [v for v in plan.view_ids if v not in views]
        current = views[-1] if views else current
        seconds += plan.stage_seconds["total"]
        stages.append(plan.stage_seconds)
    return views, seconds, _summed_stages(stages)


def _nbv(plants, space, scanner, initial, observation, config, visibility, owner, budget, row_target=None):
    from tpvp import nbv

    visited, clouds, seconds = list(initial), [observation], 0.0
    while len(visited) - len(initial) < budget:
        t = time.perf_counter()
        choice = nbv.information_gain(np.vstack(clouds), space, visited, plant_scale=1.0)
        seconds += time.perf_counter() - t
        visited.append(choice.view_id)
        clouds.append(scanner.capture(space.get(choice.view_id)).points)
    return visited[len(initial):], seconds, {"nbv": seconds}


def _oracle(plants, space, scanner, initial, observation, config, visibility, owner, budget, row_target=None):
    cover = solve_set_cover(visibility, visited=space.indices(initial), groups=owner,
                            group_targets=[1.0] * len(plants), time_limit_s=config.setcover.time_limit_s,
                            num_workers=config.setcover.num_workers)
    _, ordered = route_through([space[i] for i in cover.views], start=space.get(initial[-1]),
                               config=PathConfig(metric="euclidean"))
    return [v.id for v in ordered], cover.seconds, {"setcover": cover.seconds}


_METHODS = {"row": _row, "row_closed_loop": _row_closed_loop, "row_replan": _row_replan, "per_plant": _per_plant, "nbv": _nbv,
            "oracle": _oracle}


def _plant_coverage(visibility, owner, rows, n_plants: int) -> list[float]:
    seen = np.zeros(visibility.shape[1], dtype=bool)
    seen[visibility[rows].indices] = True
    seeable = np.asarray(visibility.sum(axis=0)).ravel() > 0
    return [float((seen & (owner == i)).sum() / max(1, (seeable & (owner == i)).sum())) for i in range(n_plants)]


def _movement(space, ids) -> float:
    points = np.array([space.get(i).position for i in ids])
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def run_benchmark(pairs, sizes, *, n_views: int = 1000, profile: str = "fine", methods=DEFAULT_METHODS,
                  spacing: float | None = None, row_target: float | None = None,
                  plant_target: float | None = None, seed: int = 0) -> dict:
    """Every row size through ``methods``; ``{"cases", "summary", "meta"}``."""
    t0, cpu = time.perf_counter(), time.process_time()
    cases = []
    for n in sizes:
        cases.append(run_case(pairs, n, n_views=n_views, profile=profile, methods=methods, spacing=spacing,
                              row_target=row_target, plant_target=plant_target, seed=seed))
    return {"cases": cases, "summary": summarise(cases), "meta": {
        "wall_seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - cpu,
        "candidates": n_views, "profile": profile, "row_target": row_target, "plant_target": plant_target,
        "seed": seed,
        "machine": f"{platform.system()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores"}}


def summarise(cases) -> dict:
    """``{"<plants>": {method: {coverage_mean, coverage_min, views, movement, plan_seconds_p50,
    cpu_seconds_p50}}}``."""
    out: dict = {}
    for n in sorted({c["plants"] for c in cases}):
        mine = [c for c in cases if c["plants"] == n]
        out[str(n)] = {}
        for method in METHODS:
            rows = [c["methods"][method] for c in mine if method in c["methods"]]
            if not rows:
                continue
            out[str(n)][method] = {
                "coverage_mean": float(np.mean([np.mean(r["coverage"]) for r in rows])),
                "coverage_min": float(min(min(r["coverage"]) for r in rows)),
                "views": float(np.mean([r["views"] for r in rows])),
                "movement": float(np.mean([r["movement"] for r in rows])),
                "plan_seconds_p50": float(statistics.median(r["plan_seconds"] for r in rows)),
                "cpu_seconds_p50": float(statistics.median(r.get("cpu_seconds", 0.0) for r in rows)),
            }
            if method == "row_equal":
                out[str(n)][method]["targets"] = [r["target"] for r in rows]
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="one row of 2 plants over 300 candidates on the bundled sample")
    parser.add_argument("--plants", type=int, nargs="+", default=[3, 5], help="row sizes (default 3 5)")
    parser.add_argument("--views", type=int, default=1000, help="candidate views (default 1000)")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(DEFAULT_METHODS),
                        help="methods to run (default all but the opt-in row_closed_loop, row_replan and row_equal; "
                        "'row' runs first, nbv takes its view count, row_equal needs per_plant)")
    parser.add_argument("--spacing", type=float, default=None,
                        help="plant spacing along the row, metres (default: neighbours edge to edge "
                             "with a 0.02 m gap, from the plants' extents)")
    parser.add_argument("--row-target", type=float, default=None,
                        help="the row plan's per-plant coverage target in (0, 1] (default the row's, 0.998)")
    parser.add_argument("--plant-target", type=float, default=None,
                        help="the per_plant method's coverage target in (0, 1] (default the profile's, 0.995)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the candidates' Poisson-disk sample (default 0)")
    parser.add_argument("--json", type=Path, help="write the cases and summary to this file")


def run(args: argparse.Namespace) -> int:
    from tpvp.bench.rows_report import format_table
    from tpvp.data.series import bundled_series, paper_pairs, series_pairs, shared_plants_dir

    if args.spacing is not None and not (np.isfinite(args.spacing) and args.spacing > 0):
        raise ValueError(f"--spacing must be a positive number of metres, got {args.spacing!r}")
    for flag, value in (("--row-target", args.row_target), ("--plant-target", args.plant_target)):
        if value is not None and not 0.0 < value <= 1.0:
            raise ValueError(f"{flag} must lie in (0, 1], got {value!r}")
    if args.quick or shared_plants_dir() is None:
        series = {s.name: s for s in bundled_series()}
        pairs = [series_pairs(series[k], last=1, kind=k)[0] for k in ("tomato", "maize")]
    else:
        every = paper_pairs()
        pairs = [p for pair in zip(every[:3], every[3:]) for p in pair]  # tomato and maize in turn
    sizes, n_views = ([2], 300) if args.quick else (args.plants, args.views)
    methods = [m for m in METHODS if m in args.methods]
    result = run_benchmark(pairs, sizes, n_views=n_views, methods=methods, spacing=args.spacing,
                           row_target=args.row_target, plant_target=args.plant_target, seed=args.seed)
    print(format_table(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0
