"""``tpvp bench planning``: the paper's view-planning benchmark (docs/method.md#the-simulator-behind-the-published-numbers, paper Sec. IV).

Protocol. Each plant pair (prior = previous day, current = this day, normalised to 0.12 m) is
turned about z by 0 and 45 degrees and started from each of the three initial views of the
paper (near-horizontal "17", oblique "8", near-top "21"): 3 tomato + 3 maize pairs x 2 x 3 = 36
cases per view space. View spaces: the 32-view hemisphere with the occluding table, and the
63-view sphere without. The current plant is the ground truth (0.002 m voxels) of a simulated
noise-free scanner; every method's views are "captured" with it and scored on it:

* ``views``: number of views captured, the initial and next-best views included;
* ``coverage``: surface coverage in percent (docs/method.md#the-simulator-behind-the-published-numbers: observed ground-truth voxels over those
  visible from the whole view space);
* ``movement``: path length from the initial view through the views in capture order, metres,
  with the simulator's sphere-detour metric (``movement_sphere``) and straight segments
  (``movement_euclidean``);
* ``plan_seconds``: planner time from registration to path (next-best-view choices are timed
  apart as ``nbv_seconds``); ``stage_seconds`` per stage.

Methods, all on the same cases in one run:

``tpvp``                the method: initial view, one prior-guided next-best view, non-rigid
                        registration, inflation, set cover, path (planner profile ``--profile``,
                        default ``fine``; the ablations below use the same profile);
``tpvp_closed_loop``    the closed loop within the cycle (profile ``closed_loop``): after the same
                        next-best view, plan, capture the first half of the plan's views (its
                        ``replan_after``), register the prior onto every scan so far and plan
                        again, until a plan is captured whole; ``plan_seconds`` is the mean per
                        plan, ``cycle_plan_seconds`` their sum, ``plans`` their number;
``tpvp_paper``          the same registration planned with the paper's settings (profile
                        ``paper``: 0.004 m surface voxels, every voxel covered);
``tpvp_no_inflation``   the same registration, set cover on the aligned prior alone (Table II);
``tpvp_initial_only``   no next-best view: register to the initial scan only (Table IV);
``rigid_prior``         rigid ICP instead of the non-rigid registration;
``nbv_5`` ... ``nbv_20`` next-best views by information gain with no prior, after 5/10/15/20
                        views (the role GMC plays in the paper's Table I);
``oracle``              set cover on the true current plant's visibility from the initial view:
                        the fewest views reaching full coverage (a lower bound);
``oracle_equal``        the same set cover with the target coverage set to the coverage ``tpvp``
                        reached in that case: the fewest views that see as much of the true plant
                        as tpvp saw (the fair lower bound; needs ``tpvp`` in the same run). The
                        summary's ``tpvp`` entry carries ``views_ratio_to_oracle_equal``, the mean
                        over cases of tpvp views / oracle_equal views; ``tpvp_closed_loop`` gets
                        its own oracle at its own coverage (``oracle_equal_views`` per case);
``all_views``           every view of the space, ordered by the path planner.

This module runs the cases and sums them up (:func:`run_benchmark`, :func:`summarise`,
:func:`check_targets`); :mod:`tpvp.bench.planning_report` writes the tables, files and pictures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from tpvp import viewspace
from tpvp.cycle import PROFILES, PlannerConfig, closed_loop_cycle, get_profile, plan_cycle
from tpvp.data.series import UNITS
from tpvp.metrics import PAPER_DETOUR_RADIUS, movement_cost, surface_coverage
from tpvp.path import route_through
from tpvp.setcover import solve_set_cover
from tpvp.sim.world import Sensing, add_sensing_arguments, sensing_from_arguments
from tpvp.viewspace import PAPER_INITIAL_VIEWS, View, ViewSpace, rotate_z

METHODS = (
    "tpvp", "tpvp_closed_loop", "tpvp_paper", "tpvp_no_inflation", "tpvp_initial_only", "rigid_prior",
    "nbv_5", "nbv_10", "nbv_15", "nbv_20", "oracle", "oracle_equal", "all_views",
)
#: The methods the issue names (``tpvp_paper`` is an extra: the paper's planner settings).
REQUIRED_METHODS = tuple(m for m in METHODS if m != "tpvp_paper")
NBV_BUDGETS = (5, 10, 15, 20)
VIEW_SPACES = ("hemisphere", "sphere")
ROTATIONS_DEG = (0.0, 45.0)


@dataclass(frozen=True)
class BenchSettings:
    """What to run: view spaces, rotations, initial views, methods, planner settings."""

    view_spaces: tuple[str, ...] = VIEW_SPACES
    rotations_deg: tuple[float, ...] = ROTATIONS_DEG
    initial_views: tuple[str, ...] = tuple(PAPER_INITIAL_VIEWS.values())
    methods: tuple[str, ...] = METHODS
    profile: str = "fine"
    voxel_size: float | None = None
    target_coverage: float | None = None
    true_size: bool = False
    """Plants at their true size in metres (file units converted), the view space, the camera
    range and the simulated world scaled to the plant; False: the paper's normalised plants."""
    sensing: Sensing = Sensing(sensor="points")
    """The simulated robot's sensing (:class:`tpvp.sim.world.Sensing`); default the paper's
    point capture. With depth images, each observation is the fusion of its frames
    (:func:`tpvp.fusion.fuse_frames` at the prior's plant scale)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``tpvp bench planning``."""
    parser.add_argument("--quick", action="store_true",
                        help="small run on the bundled sample: 2 pairs, rotation 0, oblique view")
    parser.add_argument("--dataset", action="append", metavar="DIR", default=None,
                        help="plant-series directory (repeatable); default: the paper's pairs")
    parser.add_argument("--last", type=int, default=None, metavar="N",
                        help="with --dataset: only the last N consecutive pairs of each series")
    parser.add_argument("--view-space", action="append", choices=VIEW_SPACES, default=None,
                        help="view space to run (repeatable; default both)")
    parser.add_argument("--method", action="append", choices=METHODS, default=None,
                        help="method to run (repeatable; default all)")
    parser.add_argument("--profile", choices=sorted(PROFILES), default="fine",
                        help="planner profile of the tpvp methods (default: fine; tpvp_paper "
                        "always uses 'paper')")
    parser.add_argument("--voxel-size", type=float, default=None, metavar="M",
                        help="override the profile's surface voxel size (metres) for the tpvp methods")
    parser.add_argument("--target-coverage", type=float, default=None, metavar="F",
                        help="override the profile's set-cover target coverage for the tpvp methods")
    parser.add_argument("--limit", type=int, default=None, metavar="N",
                        help="run only the first N cases per view space")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write JSON here")
    parser.add_argument("--markdown", type=Path, default=None, metavar="FILE",
                        help="write the markdown tables here")
    parser.add_argument("--plots", type=Path, default=None, metavar="DIR",
                        help="write pictures here: charts (PNG, SVG, their data as JSON), one 3D plan "
                        "page (HTML) and one SVG plan per view space")
    parser.add_argument("--page-case", type=int, default=1, metavar="N",
                        help="with --plots: the plan pages show the N-th case of each view space (default 1)")
    parser.add_argument("--true-size", action="store_true",
                        help="run the tpvp method on the same cases twice, normalised and at the "
                        "plants' true size in metres, and print both side by side")
    parser.add_argument("--units", choices=sorted(UNITS), default=None,
                        help="with --dataset: the files' unit (needed by --true-size)")
    add_sensing_arguments(parser, default="points")
    parser.add_argument("--quiet", action="store_true", help="no per-case progress lines")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark from parsed arguments; prints the tables and returns 0."""
    from tpvp.bench.planning_report import markdown_report, write_outputs, write_plots
    from tpvp.data.series import dataset_pairs, paper_pairs

    if args.dataset:
        pairs = dataset_pairs(args.dataset, last=args.last, units=args.units)
    else:
        pairs = paper_pairs(quick=args.quick)
    settings = BenchSettings(
        view_spaces=tuple(args.view_space or VIEW_SPACES),
        methods=tuple(args.method or (("tpvp",) if args.true_size else METHODS)),
        profile=args.profile,
        voxel_size=args.voxel_size,
        target_coverage=args.target_coverage,
        sensing=sensing_from_arguments(args, default="points"),
    )
    if args.quick:
        from dataclasses import replace

        pairs = _one_pair_per_kind(pairs)
        settings = replace(settings, rotations_deg=(0.0,), initial_views=(PAPER_INITIAL_VIEWS["oblique"],))
    if args.true_size:
        return _run_true_size(pairs, settings, args)
    if not pairs:
        raise ValueError("no plant pairs to benchmark")
    progress = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    if args.page_case < 1:
        raise ValueError(f"--page-case must be >= 1, got {args.page_case}")
    pages: dict[str, tuple[str, float]] = {}

    def keep_page(case: dict, page: Callable[[], str]) -> None:
        if args.plots and case["case"] == args.page_case:
            t = time.perf_counter()
            html = page()
            pages[case["view_space"]] = html, time.perf_counter() - t

    checkpoint = None
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        checkpoint = args.json.with_name(args.json.name + ".partial")
    result = run_benchmark(pairs, settings, limit=args.limit, progress=progress, checkpoint=checkpoint,
                           on_plan=keep_page)
    if checkpoint is not None:
        checkpoint.unlink(missing_ok=True)
    text = markdown_report(result)
    print(text)
    write_outputs(args, result, text)
    if args.plots:
        for line in write_plots(result, pairs, settings, args.plots, pages=pages):
            print(line)
    return 0


def _run_true_size(pairs, settings: BenchSettings, args: argparse.Namespace) -> int:
    """``--true-size``: the same cases normalised and at true size, printed side by side."""
    from dataclasses import replace

    from tpvp.bench.planning_report import true_size_report, write_outputs

    progress = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    runs = {}
    for size in ("normalised", "true size"):
        runs[size] = run_benchmark(pairs, replace(settings, true_size=size == "true size"),
                                   limit=args.limit, progress=progress)
    text = true_size_report(runs["normalised"], runs["true size"])
    print(text)
    write_outputs(args, runs, text)
    return 0


# --------------------------------------------------------------------------------------------
# Running


def run_benchmark(
    pairs: Sequence,
    settings: BenchSettings = BenchSettings(),
    *,
    limit: int | None = None,
    progress: Callable[[str], None] | None = None,
    checkpoint: Path | None = None,
    on_plan: Callable[[dict, Callable[[], str]], None] | None = None,
) -> dict:
    """Run every case and method; returns ``{"cases", "summary", "by_kind", "targets", "meta"}``.

    ``pairs`` are :class:`tpvp.data.series.PlantPair` (normalised prior and current clouds).
    With ``checkpoint`` the case records so far are rewritten to that JSON file after each case.
    ``on_plan(case, page)`` is called after each ``tpvp`` plan with the case (its ``view_space``,
    ``pair``, ``rotation_deg``, ``initial_view`` and 1-based ``case`` number in its view space)
    and a function that builds the plan's 3D page (:func:`tpvp.viewer.plan_page`).
    """
    unknown = set(settings.methods) - set(METHODS)
    if unknown:
        raise ValueError(f"methods: unknown {sorted(unknown)}; choose from {METHODS}")
    if "oracle_equal" in settings.methods and "tpvp" not in settings.methods:
        raise ValueError("methods: 'oracle_equal' sets its target to the coverage 'tpvp' reached, "
                         "so 'tpvp' must run too")
    started = time.perf_counter()
    records: list[dict] = []
    path_cache: dict = {}
    for space_name in settings.view_spaces:
        space, table = _view_space(space_name)
        cases = [(pair, rot, init) for pair in pairs for rot in settings.rotations_deg
                 for init in settings.initial_views]
        for n, (pair, rot, init) in enumerate(cases[:limit] if limit else cases, start=1):
            t0 = time.perf_counter()
            out = _run_case(pair, rot, init, space, space_name, table, settings, path_cache,
                            on_plan=None if on_plan is None else (lambda info, page: on_plan({**info, "case": n}, page)))
            records += out
            if checkpoint is not None:
                checkpoint.write_text(json.dumps({"cases": records}, default=json_default))
            if progress:
                tp = next((r for r in out if r["method"] == "tpvp"), out[0])
                progress(f"[{space_name} {n}/{len(cases)}] {pair.label} rot {rot:g} init {init}: "
                         f"{tp['method']} {tp['views']} views {tp['coverage']:.2f}% "
                         f"({time.perf_counter() - t0:.1f} s)")
    wall = time.perf_counter() - started
    result = {
        "cases": records,
        "summary": summarise(records),
        "by_kind": {s: {k: summarise([r for r in records if r["kind"] == k])[s]
                        for k in sorted({r["kind"] for r in records if r["view_space"] == s})}
                    for s in sorted({r["view_space"] for r in records})},
        "meta": _meta(wall, settings),
    }
    result["meta"]["n_cases"] = len({(r["view_space"], r["pair"], r["rotation_deg"], r["initial_view"])
                                     for r in records})
    result["targets"] = check_targets(result)
    return result


def _run_case(pair, rotation_deg, init_id, space: ViewSpace, space_name, table, settings, path_cache, on_plan=None):
    import zlib

    from tpvp import nbv
    from tpvp.scale import resolve_plant_scale
    from tpvp.sim.camera import Camera
    from tpvp.sim.scanner import GROUND_TRUTH_VOXEL, TABLE_SIZE
    from tpvp.sim.world import World

    prior, current = rotate_z(pair.prior, rotation_deg), rotate_z(pair.current, rotation_deg)
    camera, size = None, 1.0
    if settings.true_size:  # the same case at the plant's true size: every input times `size`
        size = pair.metres_per_normalised_metre
        prior, current = pair.true_size(prior), pair.true_size(current)
        space = viewspace.by_name(space.name, n=len(space), radius=space.radius * size,
                                  center=pair.true_size(space.center[None])[0])
        camera = Camera().scaled(size)
    seed = zlib.crc32(f"{pair.label} {rotation_deg:g} {init_id}".encode())
    world = World(current, settings.sensing, camera=camera or Camera(), voxel_size=GROUND_TRUTH_VOXEL * size,
                  table=table, table_size=TABLE_SIZE * size, poses=settings.sensing.pose_model(seed), seed=seed)
    scanner = world.scanner
    visibility = scanner.visibility(space)
    fusion_scale = resolve_plant_scale("auto", prior)

    def observe(views: Sequence[View]) -> np.ndarray:
        """The observation of capturing ``views``: their points, or their frames fused."""
        captures = [world.capture(v) for v in views]
        if not settings.sensing.images:
            return np.vstack([c.points for c in captures])
        from tpvp.fusion import fuse_frames

        return fuse_frames([c.frame for c in captures], plant_scale=fusion_scale).points

    base = _planner_config(settings)
    config = _with_table(base, table)
    paper = _with_table(get_profile("paper"), table)
    info = dict(view_space=space_name, pair=pair.label, kind=pair.label.split("/")[0],
                rotation_deg=float(rotation_deg), initial_view=init_id, size=size)
    init = space.get(init_id)
    obs0 = observe([init])
    methods = set(settings.methods)
    out = []

    def record(method, views: Sequence[View], **extra):
        ids = [scanner.seen_voxels(v) for v in views]
        seen = np.unique(np.concatenate(ids)) if ids else np.zeros(0, dtype=np.int64)
        positions = np.array([v.position for v in views])
        rec = dict(info, method=method, views=len(views), view_ids=[v.id for v in views],
                   coverage=100.0 * surface_coverage(seen, visibility),
                   movement_sphere=movement_cost(positions, metric="sphere", center=space.center,
                                                 radius=PAPER_DETOUR_RADIUS * size),
                   movement_euclidean=movement_cost(positions, metric="euclidean", center=space.center))
        rec["movement"] = rec["movement_sphere"]
        rec.update(extra)
        out.append(rec)

    def planned(method, plan, visited_views, nbv_seconds, reg_seconds=None):
        stages = dict(plan.stage_seconds)
        if reg_seconds is not None:  # registration reused from the tpvp run: count it
            stages["registration"] = reg_seconds
            stages["total"] += reg_seconds
        record(method, [*visited_views, *plan.views], plan_seconds=stages["total"],
               stage_seconds=stages, nbv_seconds=nbv_seconds,
               predicted_coverage=100.0 * plan.predicted_coverage, solver_status=plan.solver_status,
               flags=list(plan.flags), plant_scale=plan.plant_scale,
               chamfer_after_mm=None if plan.registration is None else 1000 * plan.registration.chamfer_after)

    need_nbv = methods & {"tpvp", "tpvp_closed_loop", "tpvp_paper", "tpvp_no_inflation", "rigid_prior"}
    if need_nbv:
        t = time.perf_counter()
        choice = nbv.prior_guided(prior, obs0, space, [init_id], camera=camera)
        nbv_s = time.perf_counter() - t
        second = space.get(choice.view_id)
        obs = observe([init, second])
        visited = [init_id, second.id]
        tpvp_plan = None
        if methods & {"tpvp", "tpvp_no_inflation", "tpvp_paper"}:
            tpvp_plan = plan_cycle(prior, obs, space, visited=visited, config=config, camera=camera)
            if "tpvp" in methods:
                planned("tpvp", tpvp_plan, [init, second], nbv_s)
                if on_plan is not None:
                    on_plan(info, _page_builder(tpvp_plan, space, info, prior, obs, visited, config))
        if "tpvp_paper" in methods:
            plan = plan_cycle(prior, obs, space, visited=visited, registration=tpvp_plan.registration,
                              config=paper, camera=camera)
            planned("tpvp_paper", plan, [init, second], nbv_s, reg_seconds=tpvp_plan.registration.seconds)
        if "tpvp_no_inflation" in methods:
            ablation = plan_cycle(prior, obs, space, visited=visited, registration=tpvp_plan.registration,
                                  config=config.model_copy(update={"inflate": False}), camera=camera)
            planned("tpvp_no_inflation", ablation, [init, second], nbv_s,
                    reg_seconds=tpvp_plan.registration.seconds)
        if "tpvp_closed_loop" in methods:
            loop = closed_loop_cycle(prior, obs, space, lambda v: world.capture(v).points, visited=visited,
                                     config=_with_table(get_profile("closed_loop"), table), camera=camera)
            totals = [p.stage_seconds["total"] for p in loop.plans]
            first = loop.plans[0]
            record("tpvp_closed_loop", [init, second, *[space.get(v) for v in loop.captured]],
                   plan_seconds=float(np.mean(totals)), cycle_plan_seconds=float(np.sum(totals)),
                   plans=len(loop.plans), stage_seconds=dict(first.stage_seconds), nbv_seconds=nbv_s,
                   predicted_coverage=100.0 * loop.plans[-1].predicted_coverage,
                   solver_status=first.solver_status, flags=sorted({f for p in loop.plans for f in p.flags}),
                   plant_scale=first.plant_scale)
        if "rigid_prior" in methods:
            rigid = plan_cycle(prior, obs, space, visited=visited, camera=camera,
                               config=config.model_copy(update={"registration_mode": "rigid"}))
            planned("rigid_prior", rigid, [init, second], nbv_s)
    if "tpvp_initial_only" in methods:
        plan = plan_cycle(prior, obs0, space, visited=[init_id], config=config, camera=camera)
        planned("tpvp_initial_only", plan, [init], 0.0)
    nbv_methods = [f"nbv_{k}" for k in NBV_BUDGETS if f"nbv_{k}" in methods]
    if nbv_methods:
        budget = max(int(m.split("_")[1]) for m in nbv_methods)
        views, seconds = _nbv_sequence(world, space, init, budget, camera)
        curve = _coverage_curve(scanner, visibility, views)
        for m in nbv_methods:
            k = int(m.split("_")[1])
            record(m, views[:k], plan_seconds=float(sum(seconds[:k])), nbv_seconds=float(sum(seconds[:k])),
                   coverage_curve=curve[:k])
    if "oracle" in methods:
        views, extra = _oracle_views(visibility, space, init, base, size)
        record("oracle", views, **extra)
    if "oracle_equal" in methods:
        # The equal-coverage oracle of every planned method that ran: its views go on that
        # method's record (`oracle_equal_views`); tpvp's is also a row of its own.
        for rec in [r for r in out if r["method"] in EQUAL_COVERAGE_METHODS]:
            seen = np.unique(np.concatenate([scanner.seen_voxels(space.get(v)) for v in rec["view_ids"]]))
            target = surface_coverage(seen, visibility)
            views, extra = _oracle_views(visibility, space, init, base, size, target_coverage=target)
            rec["oracle_equal_views"] = len(views)
            if rec["method"] == "tpvp":
                record("oracle_equal", views, target_coverage=100.0 * target, **extra)
    if "all_views" in methods:
        key = (space_name, init_id, size)
        if key not in path_cache:
            others = [v for v in space if v.id != init_id]
            _, ordered = route_through(others, start=init, config=base.path, center=space.center, plant_scale=size)
            path_cache[key] = [init, *ordered]
        record("all_views", path_cache[key])
    return out


def _oracle_views(visibility, space: ViewSpace, init: View, config: PlannerConfig, size: float, *,
                  target_coverage: float = 1.0) -> tuple[list[View], dict]:
    """The set cover on the true plant's visibility from the initial view, reaching
    ``target_coverage`` of the voxels the space sees, in path order; and its record fields."""
    t = time.perf_counter()
    cover = solve_set_cover(visibility, visited=[space.index(init.id)], target_coverage=target_coverage,
                            time_limit_s=config.setcover.time_limit_s,
                            num_workers=config.setcover.num_workers)
    chosen = [space[i] for i in cover.views]
    _, ordered = route_through(chosen, start=init, config=config.path, center=space.center, plant_scale=size)
    return [init, *ordered], dict(plan_seconds=time.perf_counter() - t, solver_status=cover.status,
                                  views_lower_bound=1.0 + cover.bound)


def _nbv_sequence(world, space: ViewSpace, init: View, budget: int, camera=None) -> tuple[list[View], list[float]]:
    """Next-best views by information gain with no prior, up to ``budget`` views in total (one
    plant scale for the sequence, from the initial scan; each capture's reported points)."""
    from tpvp import nbv
    from tpvp.scale import resolve_plant_scale

    views, seconds, clouds = [init], [0.0], [world.capture(init).points]
    scale = resolve_plant_scale("auto", None, clouds[0])
    while len(views) < min(budget, len(space)):
        t = time.perf_counter()
        choice = nbv.information_gain(np.vstack(clouds), space, [v.id for v in views], camera=camera,
                                      plant_scale=scale)
        seconds.append(time.perf_counter() - t)
        view = space.get(choice.view_id)
        views.append(view)
        clouds.append(world.capture(view).points)
    return views, seconds


def _coverage_curve(scanner, visibility, views) -> list[float]:
    seen: set[int] = set()
    out = []
    for v in views:
        seen.update(scanner.seen_voxels(v).tolist())
        out.append(100.0 * surface_coverage(np.fromiter(seen, dtype=np.int64), visibility))
    return out


# --------------------------------------------------------------------------------------------
# Summaries and targets


def summarise(records: Iterable[dict]) -> dict:
    """``{view space: {method: {views, coverage, movement, plan_seconds_p50, ...}}}``."""
    groups: dict = {}
    for r in records:
        groups.setdefault(r["view_space"], {}).setdefault(r["method"], []).append(r)
    summary: dict = {}
    for space, by_method in groups.items():
        summary[space] = {}
        for method in [m for m in METHODS if m in by_method]:
            rows = by_method[method]
            entry = {"n": len(rows)}
            for key in ("views", "coverage", "movement", "movement_sphere", "movement_euclidean"):
                vals = np.array([r[key] for r in rows], dtype=np.float64)
                entry[key] = float(vals.mean())
                entry[f"{key}_std"] = float(vals.std())
            entry["coverage_min"] = float(min(r["coverage"] for r in rows))
            secs = [r["plan_seconds"] for r in rows if r.get("plan_seconds") is not None]
            if secs:
                entry["plan_seconds_p50"] = float(np.percentile(secs, 50))
                entry["plan_seconds_p90"] = float(np.percentile(secs, 90))
            stages = [r["stage_seconds"] for r in rows if r.get("stage_seconds")]
            if stages:
                entry["stage_seconds_p50"] = {
                    k: float(np.percentile([s[k] for s in stages], 50)) for k in stages[0]}
            nbv_s = [r["nbv_seconds"] for r in rows if r.get("nbv_seconds") is not None]
            if nbv_s:
                entry["nbv_seconds_p50"] = float(np.percentile(nbv_s, 50))
            pred = [r["predicted_coverage"] for r in rows if r.get("predicted_coverage") is not None]
            if pred:
                entry["predicted_coverage"] = float(np.mean(pred))
            statuses = [r["solver_status"] for r in rows if r.get("solver_status")]
            if statuses:
                entry["solver_status"] = {s: statuses.count(s) for s in sorted(set(statuses))}
            flags = [f for r in rows for f in r.get("flags", [])]
            if flags:
                entry["flags"] = {f: flags.count(f) for f in sorted(set(flags))}
            summary[space][method] = entry
        for method in EQUAL_COVERAGE_METHODS:
            ratios = [r["views"] / r["oracle_equal_views"] for r in by_method.get(method, [])
                      if r.get("oracle_equal_views")]
            if ratios:
                summary[space][method]["views_ratio_to_oracle_equal"] = float(np.mean(ratios))
                summary[space][method]["views_ratio_to_oracle_equal_max"] = float(np.max(ratios))
        loops = by_method.get("tpvp_closed_loop", [])
        if loops:
            summary[space]["tpvp_closed_loop"]["plans_per_cycle"] = float(np.mean([r["plans"] for r in loops]))
            summary[space]["tpvp_closed_loop"]["cycle_plan_seconds_p50"] = float(
                np.percentile([r["cycle_plan_seconds"] for r in loops], 50))
        curves = [r["coverage_curve"] for r in by_method.get("nbv_20", by_method.get("nbv_15", []))
                  if r.get("coverage_curve")]
        if curves:
            k = min(len(c) for c in curves)
            summary[space]["nbv_curve"] = [float(np.mean([c[i] for c in curves])) for i in range(k)]
    return summary


#: Planned methods whose record gets the equal-coverage oracle's views (``oracle_equal_views``)
#: and whose summary the mean per-case ratio to them.
EQUAL_COVERAGE_METHODS = ("tpvp", "tpvp_closed_loop")


#: The issue's bound on tpvp views over the equal-coverage oracle's (mean of per-case ratios).
ORACLE_EQUAL_RATIO = 1.10


def check_targets(result: dict) -> list[dict]:
    """The issue's targets, each ``{name, view_space, value, threshold, met}``."""
    out = []
    for space, s in result["summary"].items():
        tp = s.get("tpvp")
        if tp is None:
            continue
        out.append(target_entry("coverage >= 99.0 %", space, tp["coverage"], 99.0, tp["coverage"] >= 99.0))
        if "oracle" in s:
            bound = s["oracle"]["views"] + 1.0
            out.append(target_entry("views <= oracle + 1", space, tp["views"], bound, tp["views"] <= bound))
        if "views_ratio_to_oracle_equal" in tp:
            ratio = tp["views_ratio_to_oracle_equal"]
            out.append(target_entry(f"views / oracle_equal views <= {ORACLE_EQUAL_RATIO:.2f}", space, ratio,
                                    ORACLE_EQUAL_RATIO, ratio <= ORACLE_EQUAL_RATIO,
                                    note="mean of per-case ratios"))
        curve = s.get("nbv_curve")
        if curve:
            k = next((i + 1 for i, c in enumerate(curve) if c >= tp["coverage"]), None)
            out.append(target_entry(
                "fewer views than NBV for the same coverage", space, tp["views"],
                None if k is None else float(k), k is None or tp["views"] < k,
                note=f"NBV mean coverage reaches {tp['coverage']:.2f} % after "
                     f"{k if k else f'more than {len(curve)}'} views"))
        if "plan_seconds_p50" in tp:
            p50 = tp["plan_seconds_p50"]
            out.append(target_entry("planner p50 <= 1.0 s", space, p50, 1.0, p50 <= 1.0,
                                    note=f"{os.cpu_count()} CPU cores, shared"))
        if "tpvp_no_inflation" in s:
            ni = s["tpvp_no_inflation"]["coverage"]
            out.append(target_entry("inflation raises coverage", space, tp["coverage"], ni, tp["coverage"] > ni))
        if "tpvp_initial_only" in s:
            io = s["tpvp_initial_only"]["coverage"]
            out.append(target_entry("the NBV helps (coverage)", space, tp["coverage"], io, tp["coverage"] >= io))
    return out


def target_entry(name, space, value, threshold, met, note=None) -> dict:
    """One target's ``{name, view_space, value, threshold, met}`` (and ``note`` when given)."""
    entry = {"name": name, "view_space": space, "value": value, "threshold": threshold, "met": bool(met)}
    if note:
        entry["note"] = note
    return entry


# --------------------------------------------------------------------------------------------
# Helpers


def _page_builder(plan, space: ViewSpace, info: dict, prior, observation, visited, config: PlannerConfig):
    """A function building the plan's 3D page (deferred: only the chosen case's page is built)."""
    def build() -> str:
        from tpvp.viewer import plan_page

        title = (f"TPVP plan: {info['pair']}, rotation {info['rotation_deg']:g} deg, initial view "
                 f"{info['initial_view']}, {info['view_space']} ({len(space)} views)")
        return plan_page(plan, space, title=title, prior=prior, observation=observation, visited=visited,
                         sphere_radius=config.path.sphere_radius)

    return build


def _planner_config(settings: BenchSettings) -> PlannerConfig:
    """The profile of the tpvp methods with the benchmark's overrides."""
    config = get_profile(settings.profile)
    if settings.voxel_size is not None:
        config = config.model_copy(update={"visibility": config.visibility.model_copy(
            update={"voxel_size": float(settings.voxel_size)})})
    if settings.target_coverage is not None:
        config = config.model_copy(update={"setcover": config.setcover.model_copy(
            update={"target_coverage": float(settings.target_coverage)})})
    return PlannerConfig.model_validate(config.model_dump())


def _with_table(config: PlannerConfig, table: bool) -> PlannerConfig:
    return config.model_copy(update={"visibility": config.visibility.model_copy(update={"table": table})})


def _view_space(name: str) -> tuple[ViewSpace, bool]:
    """The paper's view space of that name and whether it has the table."""
    if name == "hemisphere":
        return viewspace.hemisphere(), True
    if name == "sphere":
        return viewspace.sphere(), False
    raise ValueError(f"view space must be one of {VIEW_SPACES}, got {name!r}")


def _one_pair_per_kind(pairs):
    seen, out = set(), []
    for p in reversed(pairs):  # the latest pair of each kind
        kind = p.label.split("/")[0]
        if kind not in seen:
            seen.add(kind)
            out.append(p)
    return out[::-1]


def _meta(wall: float, settings: BenchSettings) -> dict:
    try:
        import torch

        threads = torch.get_num_threads()
    except ImportError:  # pragma: no cover
        threads = None
    cpu = platform.processor() or platform.machine()
    return {
        "wall_seconds": wall,
        "machine": f"{platform.system()} {cpu}, {os.cpu_count()} CPU cores, torch threads {threads}",
        "python": sys.version.split()[0],
        "n_cases": None,
        "view_spaces": list(settings.view_spaces),
        "rotations_deg": list(settings.rotations_deg),
        "initial_views": list(settings.initial_views),
        "methods": list(settings.methods),
        "profile": settings.profile,
        "sensing": {"sensor": settings.sensing.sensor, "pose_error": [settings.sensing.pose_error.translation * 1e3,
                                                                      settings.sensing.pose_error.rotation],
                    "hand_eye_error": [settings.sensing.hand_eye_error.translation * 1e3,
                                       settings.sensing.hand_eye_error.rotation]},
        "planner": _planner_config(settings).model_dump(mode="json"),
    }


def json_default(obj):
    """``json.dumps``' ``default`` for the numpy scalars and arrays in a result."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
