"""``tpvp bench large-space``: planning one real plant over a large reachable view space.

Protocol. The bundled tomato pair (prior 03-08, current 03-10, normalised to 0.12 m) stands on
the hemisphere setting's table. The candidates are a Poisson-disk sample of ``n`` positions
(default 1000) in an axis-aligned box 0.8 x 0.8 x 0.5 m over the table around the plant (a row
segment's reachable space, both sides), at least 0.17 m from the current plant's vertical axis
(0.05 m more than the plant's radius), each looking at the nearest point of that axis; or
(``space="shell"``) in a spherical shell 0.3-0.6 m from the current plant's centroid at
elevations 0-90 degrees (the upper half, above the table), each looking at the centroid. The noise-free simulated scanner captures two
views (those nearest the paper's oblique initial view and its mirror about the plant's axis);
:func:`tpvp.cycle.plan_cycle` then plans from the prior and that observation. Each of
``repeats`` runs plans the same inputs; the row reports the median (p50) seconds of the
visibility and set cover stages and of the whole cycle, the CPU seconds of those two stages run
again on the same inputs (p50, all threads; unlike wall time not inflated by other work on a
shared machine), the set
cover's status, objective and bound (of the last run; every run's status, views and bound
too), and the coverage the scanner measures for the visited and
planned views. ``load`` processes spinning on the CPU beside the plans stand for other work on
the machine (the test suite running beside a planner); they stop before the CPU re-runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tpvp import viewspace
from tpvp.bench import cpu_load
from tpvp.cycle import PROFILES, get_profile, plan_cycle
from tpvp.cycle.plan import _cover, _visibility

#: The box around the plant, edges in metres (its floor at the plant's lowest point).
BOX_SIZE = (0.8, 0.8, 0.5)
#: Views keep this distance from the plant's vertical axis: the normalised plant's largest
#: distance from its centroid (0.12 m, so no plant point is farther from the axis) plus 0.05 m.
BOX_CLEARANCE = 0.17
#: The shell's inner and outer radii around the current plant's centroid, metres.
SHELL_RADII = (0.3, 0.6)
#: Candidate regions of the benchmark.
SPACES = ("box", "shell")


@dataclass(frozen=True)
class LargeSpaceRow:
    """One plant, ``n_views`` box candidates; seconds are medians over ``repeats`` runs."""

    plant: str
    space: str
    n_views: int
    repeats: int
    profile: str
    load: int
    visibility_seconds: float
    visibility_cpu_seconds: float
    setcover_seconds: float
    setcover_cpu_seconds: float
    total_seconds: float
    status: str
    runs: tuple[tuple[str, float, float], ...]
    objective: float
    bound: float
    time_limit_s: float
    planned_views: int
    predicted_coverage: float
    measured_coverage: float
    surface_voxels: int
    machine: str


def box_parameters(plant: np.ndarray, n_views: int = 1000, seed: int = 0) -> dict:
    """Keyword arguments of ``tpvp.viewspace.build("box", ...)`` for the benchmark's box around
    ``plant`` (N, 3): centred on its vertical axis (through its centroid, from its lowest to its
    highest point), aimed at that axis. Plain numbers, so the same dict is a service body."""
    bottom, top = float(plant[:, 2].min()), float(plant[:, 2].max())
    centroid = [float(v) for v in plant.mean(axis=0)]
    return {"n": int(n_views), "center": [centroid[0], centroid[1], bottom + 0.5 * BOX_SIZE[2]],
            "size": list(BOX_SIZE), "target": centroid, "aim": "axis", "axis_z": [bottom, top],
            "clearance": BOX_CLEARANCE, "seed": int(seed)}


def shell_parameters(plant: np.ndarray, n_views: int = 1000, seed: int = 0) -> dict:
    """Keyword arguments of ``tpvp.viewspace.build("shell", ...)`` for the benchmark's shell
    around ``plant`` (N, 3): :data:`SHELL_RADII` from its centroid, elevations 0-90 degrees,
    aimed at the centroid (the builder's default). Plain numbers, as :func:`box_parameters`."""
    centroid = [float(v) for v in plant.mean(axis=0)]
    return {"n": int(n_views), "center": centroid, "inner_radius": SHELL_RADII[0],
            "outer_radius": SHELL_RADII[1], "min_elevation_deg": 0.0, "seed": int(seed)}


def large_space_case(n_views: int = 1000, seed: int = 0, space: str = "box"):
    """``(pair, view space, scanner, visited ids, observation)`` of the benchmark's case over
    the ``space`` region (one of :data:`SPACES`)."""
    from tpvp.data.series import bundled_series, series_pairs
    from tpvp.sim.scanner import GroundTruth, Scanner

    if space not in SPACES:
        raise ValueError(f"space must be one of {list(SPACES)}, got {space!r}")
    tomato = next(s for s in bundled_series() if s.name == "tomato")
    pair = series_pairs(tomato, last=1, kind="tomato")[0]
    parameters = box_parameters if space == "box" else shell_parameters
    space = viewspace.build(space, **parameters(pair.current, n_views, seed))
    centroid = pair.current.mean(axis=0)
    oblique = viewspace.sphere().get(viewspace.PAPER_INITIAL_VIEWS["oblique"]).position
    visited = []
    for offset in (oblique, oblique * [-1.0, -1.0, 1.0]):
        nearest = np.argmin(np.linalg.norm(space.positions - (centroid + offset), axis=1))
        visited.append(space.ids[int(nearest)])
    scanner = Scanner(GroundTruth.from_points(pair.current), table=True)
    observation = np.vstack([scanner.capture(space.get(i)).points for i in visited])
    return pair, space, scanner, visited, observation


def large_space_row(n_views: int = 1000, *, repeats: int = 3, profile: str = "fine", seed: int = 0,
                    space: str = "box", load: int = 0) -> LargeSpaceRow:
    """Run the large-space case over ``space`` ``repeats`` times, with ``load`` spinning
    processes beside the runs, and return its row (see the module)."""
    from tpvp.metrics import surface_coverage

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if load < 0:
        raise ValueError(f"load must be >= 0, got {load}")
    region = space
    pair, space, scanner, visited, observation = large_space_case(n_views, seed, region)
    config = get_profile(profile)
    config = config.model_copy(update={"visibility": config.visibility.model_copy(update={"table": True})})
    with cpu_load(load):
        plans = [plan_cycle(pair.prior, observation, space, visited=visited, config=config) for _ in range(repeats)]
    plan = plans[-1]
    cpu = np.array([_stage_cpu_seconds(plan.approximation, space, space.indices(visited), config, plan.plant_scale)
                    for _ in range(repeats)])
    seen = scanner.visibility(space)
    captured = np.asarray(seen[space.indices(list(visited) + list(plan.view_ids))].sum(axis=0)).ravel()
    coverage = surface_coverage(np.flatnonzero(captured), seen)

    def p50(stage: str) -> float:
        return float(statistics.median(p.stage_seconds[stage] for p in plans))

    return LargeSpaceRow(
        plant=pair.label, space=region, n_views=len(space), repeats=repeats, profile=profile, load=load,
        visibility_seconds=p50("visibility"), visibility_cpu_seconds=float(np.median(cpu[:, 0])),
        setcover_seconds=p50("setcover"), setcover_cpu_seconds=float(np.median(cpu[:, 1])), total_seconds=p50("total"),
        status=plan.solver_status, runs=tuple((p.solver_status, p.objective, p.bound) for p in plans),
        objective=plan.objective, bound=plan.bound,
        time_limit_s=config.setcover.time_limit_s, planned_views=len(plan.views),
        predicted_coverage=plan.predicted_coverage, measured_coverage=coverage,
        surface_voxels=plan.cover.n_voxels if plan.cover is not None else 0,
        machine=f"{platform.system()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores",
    )


def _stage_cpu_seconds(approximation: np.ndarray, space, visited: list[int], config,
                       scale: float) -> tuple[float, float]:
    """CPU seconds (all threads of this process) of the visibility and set cover stages on the
    plan's inputs (its lengths at the plan's plant ``scale``): unlike wall time, not inflated by
    other work on a shared machine."""
    start = time.process_time()
    visibility = _visibility(approximation, space, config.visibility, None, scale)
    middle = time.process_time()
    _cover(visibility, visited, (), None, config.setcover)
    return middle - start, time.process_time() - middle


def format_row(row: LargeSpaceRow) -> str:
    """The row as a small markdown table, with its case line and, over several runs, each
    run's status, views and bound."""
    lines = [
        f"large space: {row.plant}, {row.n_views} {row.space} candidates, profile {row.profile}, "
        f"p50 of {row.repeats} runs, {row.machine}" + (f", {row.load} spinning processes beside" if row.load else ""),
        "| candidates | visibility s (CPU s) | set cover s (CPU s) | total s | status | views (bound) "
        "| predicted % | measured % |",
        "|---:|---:|---:|---:|---|---:|---:|---:|",
        f"| {row.n_views} | {row.visibility_seconds:.2f} ({row.visibility_cpu_seconds:.2f}) "
        f"| {row.setcover_seconds:.2f} ({row.setcover_cpu_seconds:.2f}) | {row.total_seconds:.2f} "
        f"| {row.status} | {row.objective:g} ({row.bound:g}) | {100 * row.predicted_coverage:.2f} "
        f"| {100 * row.measured_coverage:.2f} |",
    ]
    if len(row.runs) > 1:
        lines.append("runs: " + ", ".join(f"{status} {objective:g} ({bound:g})" for status, objective, bound in row.runs))
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``tpvp bench large-space``."""
    parser.add_argument("--views", type=int, default=1000, metavar="N", help="candidates (default 1000)")
    parser.add_argument("--space", choices=SPACES, default="box", help="candidate region (default box)")
    parser.add_argument("--load", type=int, default=0, metavar="P",
                        help="processes spinning on the CPU beside the plans (default 0)")
    parser.add_argument("--repeats", type=int, default=3, metavar="R", help="runs; seconds are their p50 (default 3)")
    parser.add_argument("--profile", choices=sorted(PROFILES), default="fine", help="planner profile (default fine)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the Poisson-disk sample (default 0)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the row as JSON here")


def run(args: argparse.Namespace) -> int:
    """Run the case, print the row, optionally write it as JSON; returns 0."""
    row = large_space_row(args.views, repeats=args.repeats, profile=args.profile, seed=args.seed,
                          space=args.space, load=args.load)
    print(format_row(row))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(asdict(row), indent=2) + "\n")
    return 0
