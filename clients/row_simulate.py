"""``tpvp simulate --row N``: a crop row of N real plant series scanned cycle after cycle.

**The row.** Plant k is series ``k mod S`` of the series ``tpvp simulate`` plays (the bundled ones
or ``--dataset``), mapped by its series' one similarity (:func:`tpvp_scanner.simulate.series_frame`:
the last frame's centroid to the origin, its farthest point at 0.12 m), lifted so that its last
frame's lowest point is at z = 0, and moved to x = k * spacing (default: twice the widest plant's
half-width along the row over the season plus 0.02 m). Cycle c shows frame c of every
series; the season has as many cycles as the shortest series.

**The robot.** The candidates are :func:`tpvp.rows.row_view_space` with the row benchmark's box
(0.8 m across the row, 0 to 0.5 m high, 0.12 m beyond each end plant, at least 0.05 m from every
point of the grown plants, each view looking across the row), built once and sent as explicit
views, so the planner and the scanner share the poses. The simulated scanner sees the union of
the row's true plants: neighbours occlude each other. Each plant's initial view is the candidate
nearest to the plant's position + (0, -0.3, 0.15) m (one side of the row).

**Cycles.**

- cycle 1 (no priors yet): the initial views, then next-best views over the whole row by
  information gain (``nbv``, ``information_gain``, plant scale 1), until an NBV's gain is at most
  ``gain_stop`` x the first one's or ``first_cycle_views`` views (initial ones included) are
  scanned;
- every later cycle: the initial views, then the row's next-best view (``row_nbv``: prior-guided
  over every plant's stored prior, from the initial scans), then one row plan (``plan_row``:
  every plant's stored prior, the fused scans so far) and its views scanned in path order; then,
  up to ``replans`` times, the row planned again from every scan of the cycle with every scanned
  view visited and inflation off (the scans now show what grew; growth candidates around so much
  observed surface would only ask for views behind it), and the views it adds scanned, stopping
  early when a re-plan adds none;
- after each cycle the fused scans are split among the plants by position (a point belongs to
  the plant standing nearest along the row) and each share is uploaded as that plant's next
  prior: the prior of cycle c + 1 is what the robot saw in cycle c, never the ground truth.

**Measures.** Per-plant coverage as ``tpvp bench rows`` measures it: of the ground-truth voxels
the plant owns (the nearest true plant) that some candidate sees, the fraction the captured
views see. Movement: the Euclidean length of the scanning sequence. A failed cycle (the service
refused the row, ...) is reported and ends the season. Its table:
:func:`tpvp_scanner.season_report.format_row_table`.
"""

from __future__ import annotations

import math
import re
import secrets
import time
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from tpvp.bench.rows import (INITIAL_OFFSET, ROW_CLEARANCE, ROW_HEIGHT, ROW_GAP, ROW_MARGIN, ROW_WIDTH,
                             _plant_coverage)
from tpvp.data.series import PlantSeries
from tpvp.rows import REPLAN_OVERRIDES, nearest_plant, row_axis, row_view_space
from tpvp.sim.camera import camera_from
from tpvp.sim.scanner import GROUND_TRUTH_VOXEL, GroundTruth, Scanner
from tpvp.viewspace import ViewSpace

from tpvp_client.client import Client
from tpvp_client.models import ViewSpaceSpec
from tpvp_scanner.season_report import json_ready
from tpvp_scanner.simulate import Progress, fuse_union, planner_config, quiet, series_frame

__all__ = ["RowSimulationOptions", "RowCycleResult", "RowSimulationReport", "simulate_row", "QUICK"]


@dataclass(frozen=True)
class RowSimulationOptions:
    """Knobs of a simulated row season (defaults: the row benchmark's setting)."""

    plants: int = 3
    """Plants in the row."""
    spacing: float | None = None
    """Distance between neighbouring plants along the row, metres (None: twice the widest plant's
    half-width along the row over the whole season plus 0.02 m, so that every plant stays inside its
    half-interval: the simulator splits its scans among the plants at the midpoints)."""
    n_views: int = 1000
    """Candidate views around the row."""
    max_cycles: int | None = None
    """Only the first ``max_cycles`` cycles."""
    first_cycle_views: int | None = None
    """View budget of the first cycle, initial views included (None: the planner's
    ``first_cycle.max_views`` per plant)."""
    gain_stop: float | None = None
    """First cycle: stop when an NBV's gain is at most this fraction of the first one's (None:
    the planner's ``first_cycle.gain_threshold``)."""
    camera: str = "paper"
    """Camera preset of the simulated scanner, sent with every NBV and plan."""
    profile: str | None = "fine"
    """Planner profile of every row plan (None: the service's default)."""
    redundancy: int | None = None
    """Views each surface voxel must be seen by (the planner's ``setcover.redundancy``; None: the
    profile's, 1)."""
    monotone: bool = False
    """Ask for the views in order along the row (a rail robot) instead of the shortest path."""
    replans: int = 1
    """Re-plans of each planned cycle from all of its scans (0: one row plan per cycle)."""
    noise_std: float = 0.0
    dropout: float = 0.0
    seed: int = 0
    plant_prefix: str = "row"
    """Plant ids are ``<prefix>-<run token>-<series>-<k>``."""

    def __post_init__(self) -> None:
        if self.plants < 1:
            raise ValueError(f"plants must be >= 1, got {self.plants}")
        if self.spacing is not None and not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ValueError(f"spacing must be a positive number of metres, got {self.spacing}")
        if self.n_views < 2:
            raise ValueError(f"n_views must be >= 2, got {self.n_views}")
        if self.max_cycles is not None and self.max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {self.max_cycles}")
        if self.first_cycle_views is not None and self.first_cycle_views < self.plants:
            raise ValueError(f"first_cycle_views must be >= the {self.plants} initial views, got {self.first_cycle_views}")
        if self.gain_stop is not None and not 0.0 <= self.gain_stop < 1.0:
            raise ValueError(f"gain_stop must be in [0, 1), got {self.gain_stop}")
        if isinstance(self.replans, bool) or not isinstance(self.replans, int) or self.replans < 0:
            raise ValueError(f"replans must be an integer >= 0, got {self.replans!r}")
        planner_config(self.profile, self.redundancy)  # ValueError for a bad redundancy
        camera_from(self.camera)  # ValueError for an unknown preset

    def first_cycle_rule(self) -> tuple[int, float]:
        """``(view budget, gain fraction)`` of the first cycle."""
        from tpvp.cycle import FirstCycleConfig

        default = FirstCycleConfig()
        budget = default.max_views * self.plants if self.first_cycle_views is None else self.first_cycle_views
        return budget, default.gain_threshold if self.gain_stop is None else self.gain_stop


#: What ``tpvp simulate --row N --quick`` runs: 2 cycles over 150 candidates, a first cycle of at
#: most 2 views per plant (initial ones included), the paper profile.
QUICK = {"n_views": 150, "max_cycles": 2, "first_cycle_views_per_plant": 2, "profile": "paper"}


@dataclass(frozen=True)
class RowCycleResult:
    """One cycle of the row. Coverage fractions per plant in the row's order; lengths metres."""

    cycle: int
    frames: tuple[str, ...]
    kind: str  # "first" (NBV only, no priors) or "planned"
    status: str  # "ok" or "failed"
    error: str | None = None
    views: int = 0  # views scanned, initial ones included
    view_ids: tuple[str, ...] = ()
    coverage: tuple[float, ...] = ()
    predicted: tuple[float, ...] = ()  # the last row plan's per-plant predicted coverage (planned cycles)
    nbv_view: str | None = None  # the row's next-best view (planned cycles)
    replans: int = 0  # re-plans sent after the first row plan
    replan_views: int = 0  # views the re-plans added
    coverage_before_replan: tuple[float, ...] = ()  # per plant, measured after the first plan's views
    movement: float = math.nan
    planner_seconds: float = math.nan  # the NBV calls (first) or the NBV and row plan calls (planned)
    solver_status: str | None = None
    wall_seconds: float = math.nan


@dataclass(frozen=True)
class RowSimulationReport:
    options: RowSimulationOptions
    plant_ids: tuple[str, ...]
    series: tuple[str, ...]
    candidates: int
    spacing: float
    """The spacing the row was laid out at, metres."""
    cycles: tuple[RowCycleResult, ...]
    seconds: float
    server: str

    def to_json(self) -> dict[str, Any]:
        return json_ready({"server": self.server, "seconds": self.seconds, "options": asdict(self.options),
                      "plant_ids": list(self.plant_ids), "series": list(self.series),
                      "candidates": self.candidates, "spacing": self.spacing, "cycles": [asdict(c) for c in self.cycles]})


@dataclass
class _Row:
    """The simulated row: every plant's frames in the row's frame, the candidates, the ids."""

    client: Client
    options: RowSimulationOptions
    series: list[PlantSeries]
    plant_ids: list[str]
    positions: np.ndarray  # (P, 3)
    frames: list[list[np.ndarray]]  # [plant][cycle] -> (N, 3) metres
    space: ViewSpace
    spec: ViewSpaceSpec
    initial: list[str]
    progress: Progress
    etags: list[str | None]

    def world(self, cycle: int):
        """The scanner of cycle ``cycle`` (0-based) over the union of the true plants, its
        visibility and the owner (plant index) of each ground-truth voxel."""
        o = self.options
        truths = [frames[cycle] for frames in self.frames]
        gt = GroundTruth.from_points(np.vstack(truths), GROUND_TRUTH_VOXEL)
        scanner = Scanner(gt, camera=camera_from(o.camera), noise_std=o.noise_std, dropout=o.dropout,
                          seed=o.seed + 1000 * cycle)
        owner, _ = nearest_plant(truths, gt.centers)
        return scanner, scanner.visibility(self.space), owner

    def split(self, points: np.ndarray) -> list[np.ndarray]:
        """Each point to the plant standing nearest along the row."""
        _, axis = row_axis(self.positions)
        along = points @ axis
        stands = self.positions @ axis
        nearest = np.argmin(np.abs(along[:, None] - stands[None, :]), axis=1)
        return [points[nearest == k] for k in range(len(self.plant_ids))]

    def first_cycle(self, scanner: Scanner, scans: list) -> dict[str, Any]:
        budget, gain_stop = self.options.first_cycle_rule()
        visited = list(self.initial)
        first_gain, seconds = None, 0.0
        row_id = f"{self.plant_ids[0]}-nbv"[:64]  # information gain needs no stored plant
        while len(visited) < min(budget, len(self.space)):
            t0 = time.perf_counter()
            choice = self.client.nbv(row_id, fuse_union(scans, GROUND_TRUTH_VOXEL), self.spec, visited=visited,
                                     method="information_gain", camera=self.options.camera, plant_scale=1.0)
            seconds += time.perf_counter() - t0
            first_gain = choice.gain if first_gain is None else first_gain
            if choice.gain <= 0 or choice.gain <= gain_stop * first_gain:
                break
            visited.append(choice.view.id)
            scans.append(scanner.capture(self.space.get(choice.view.id)))
            self.progress(f"    nbv {len(visited)}: view {choice.view.id} (gain {choice.gain:.0f})")
        return {"visited": visited, "planner_seconds": seconds}

    def planned_cycle(self, scanner: Scanner, scans: list) -> dict[str, Any]:
        o = self.options
        plants = list(zip(self.plant_ids, self.positions.tolist()))
        config = planner_config(o.profile, o.redundancy)
        t0 = time.perf_counter()
        nbv = self.client.row_nbv(plants, fuse_union(scans, GROUND_TRUTH_VOXEL), self.spec, visited=self.initial,
                                  camera=o.camera)
        seconds = time.perf_counter() - t0
        visited = [*self.initial, nbv.view.id]
        scans.append(scanner.capture(self.space.get(nbv.view.id)))
        self.progress(f"    row nbv: view {nbv.view.id} (gain {nbv.gain:.3f})")
        plan, took = self.plan(plants, scans, visited, config)
        seconds += took
        self.progress(f"    row plan {len(plan.views)} views ({plan.solver_status}), predicted "
                      + ", ".join(f"{c:.1%}" for c in plan.plant_coverage.values()))
        self.scan(scanner, scans, visited, plan.view_ids)
        before = list(visited)
        again = {**(config or {}), **REPLAN_OVERRIDES}
        replans = 0
        while replans < o.replans:
            plan, took = self.plan(plants, scans, visited, again)
            seconds += took
            replans += 1
            seen = set(visited)
            new = [v for v in plan.view_ids if v not in seen]
            self.progress(f"    re-plan {replans}: {len(new)} more views")
            self.scan(scanner, scans, visited, new)
            if not new:
                break
        return {"visited": visited, "planner_seconds": seconds, "nbv_view": nbv.view.id,
                "predicted": tuple(p.coverage for p in plan.plants), "solver_status": plan.solver_status,
                "replans": replans, "replan_views": len(visited) - len(before), "visited_before_replan": before}

    def plan(self, plants: list, scans: list, visited: list[str], config: dict | None):
        """One row plan from every scan so far with ``visited`` scanned, from the last of them:
        ``(plan, seconds)``."""
        t0 = time.perf_counter()
        plan = self.client.plan_row(plants, fuse_union(scans, GROUND_TRUTH_VOXEL), self.spec, visited=visited,
                                    current_view=visited[-1], config=config, monotone=self.options.monotone,
                                    camera=self.options.camera)
        return plan, time.perf_counter() - t0

    def scan(self, scanner: Scanner, scans: list, visited: list[str], view_ids) -> None:
        """Capture ``view_ids`` in order; ``scans`` and ``visited`` grow in place."""
        for view_id in view_ids:
            scans.append(scanner.capture(self.space.get(view_id)))
            visited.append(view_id)

    def upload(self, fused: np.ndarray, label: str) -> None:
        for k, (plant_id, share) in enumerate(zip(self.plant_ids, self.split(fused))):
            version = self.client.put_prior(plant_id, share, label=label, if_match=self.etags[k],
                                            create_only=self.etags[k] is None)
            self.etags[k] = version.etag

    def run(self, n_cycles: int) -> list[RowCycleResult]:
        rows: list[RowCycleResult] = []
        for index in range(n_cycles):
            cycle = index + 1
            kind = "first" if self.etags[0] is None else "planned"
            frames = tuple(s.frames[index].name for s in self.series)
            self.progress(f"  [row of {len(self.plant_ids)}] cycle {cycle}/{n_cycles} ({kind})")
            t0 = time.perf_counter()
            try:
                scanner, visibility, owner = self.world(index)
                scans = [scanner.capture(self.space.get(v)) for v in self.initial]
                out = (self.first_cycle if kind == "first" else self.planned_cycle)(scanner, scans)
                visited = out.pop("visited")
                before = out.pop("visited_before_replan", None)
                self.upload(fuse_union(scans, GROUND_TRUTH_VOXEL), label=f"cycle {cycle}")
                coverage = _plant_coverage(visibility, owner, self.space.indices(visited), len(self.plant_ids))
                if before is not None:
                    out["coverage_before_replan"] = tuple(
                        _plant_coverage(visibility, owner, self.space.indices(before), len(self.plant_ids)))
                positions = np.array([self.space.get(v).position for v in visited])
                row = RowCycleResult(
                    cycle=cycle, frames=frames, kind=kind, status="ok", views=len(visited), view_ids=tuple(visited),
                    coverage=tuple(coverage), movement=float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
                    wall_seconds=time.perf_counter() - t0, **out)
            except Exception as exc:  # noqa: BLE001 - reported in the table; the season ends
                rows.append(RowCycleResult(cycle=cycle, frames=frames, kind=kind, status="failed",
                                           error=f"{type(exc).__name__}: {exc}", wall_seconds=time.perf_counter() - t0))
                self.progress(f"    FAILED: {type(exc).__name__}: {exc}")
                break
            rows.append(row)
            self.progress(f"    {row.views} views, coverage " + ", ".join(f"{c:.2%}" for c in row.coverage)
                          + f", movement {row.movement:.2f} m, {row.wall_seconds:.1f} s")
        return rows


def _plant_id(prefix: str, token: str, series: str, k: int) -> str:
    """``<prefix>-<token>-<series>-<k>`` in the plant id charset, the plant's index kept."""
    head = re.sub(r"[^A-Za-z0-9._-]", "_", f"{prefix}-{token}-{series}")
    head = head if head[:1].isalnum() else "p" + head
    return f"{head[:60 - len(str(k))]}-{k}"


def simulate_row(client: Client, series: Sequence[PlantSeries], options: RowSimulationOptions = RowSimulationOptions(),
                 *, token: str | None = None, progress: Progress | None = None) -> RowSimulationReport:
    """A season of a row of ``options.plants`` plants made of ``series`` in turn (see the module
    docstring); plants are created on the service behind ``client``."""
    if not series:
        raise ValueError("series must hold at least one plant series")
    progress = progress or quiet
    token = token or secrets.token_hex(3)
    t_start = time.perf_counter()
    chosen = [series[k % len(series)] for k in range(options.plants)]
    frames = []
    for s in chosen:
        similarity = series_frame(s)
        clouds = [similarity.apply(f.load()) for f in s.frames]
        frames.append([c - np.array([0.0, 0.0, float(clouds[-1][:, 2].min())]) for c in clouds])
    # default: every plant inside its half-interval (the fused scans are split at the midpoints)
    spacing = options.spacing if options.spacing is not None else (
        2.0 * max(float(np.abs(np.vstack(f)[:, 0]).max()) for f in frames) + ROW_GAP)
    positions = np.array([[k * spacing, 0.0, 0.0] for k in range(options.plants)])
    frames = [[c + positions[k] for c in f] for k, f in enumerate(frames)]
    grown = np.vstack([f[-1] for f in frames])
    space = row_view_space(positions, width=ROW_WIDTH, height=ROW_HEIGHT, margin=ROW_MARGIN,
                           aim_z=(float(grown[:, 2].min()), float(grown[:, 2].max())), n=options.n_views,
                           clearance=ROW_CLEARANCE, points=grown, seed=options.seed)
    initial = [space.ids[int(np.argmin(np.linalg.norm(space.positions - (p + INITIAL_OFFSET), axis=1)))]
               for p in positions]
    initial = list(dict.fromkeys(initial))  # two plants may share their nearest candidate
    ids = [_plant_id(options.plant_prefix, token, s.name, k) for k, s in enumerate(chosen)]
    row = _Row(client, options, chosen, ids, positions, frames, space, ViewSpaceSpec.from_views(space), initial,
               progress, [None] * len(ids))
    n_cycles = min(len(s.frames) for s in chosen)
    if options.max_cycles is not None:
        n_cycles = min(n_cycles, options.max_cycles)
    cycles = row.run(n_cycles)
    server = "in-process" if client.is_local else str(client.base_url)
    return RowSimulationReport(options, tuple(ids), tuple(s.name for s in chosen), len(space), float(spacing), tuple(cycles),
                               time.perf_counter() - t_start, server)
