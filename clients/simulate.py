"""The simulated scanner: a greenhouse season of periodic scans played against a TPVP service.

For each plant series (time-ordered real scans of one plant) and each rotation, one *plant* is
created on the service and every frame of the series becomes one *cycle*:

- **cycle 1** (no prior yet): scan the initial view, then ask the service for next-best views by
  information gain (``/nbv``, ``information_gain``) and scan each, until the gain falls below
  ``gain_stop`` times the first gain or ``first_cycle_views`` views are scanned;
- **every later cycle** (the paper's Fig. 3): scan the initial view; ask for the NBV
  (``prior_guided``, the stored prior's unseen surface) and scan it; register the prior onto
  both scans (``/register``); plan with ``include_path`` (``/plan``); scan the planned views in
  path order; then, up to ``replans`` times, send all of the cycle's scans as the observation
  again with every scanned view as ``visited`` (a fresh ``/register`` and ``/plan``)
  and scan what the new plan adds: surface the planned views found (a new leaf only partly seen
  by the first two scans) then gets covered;
- after each cycle the cycle's fused model is uploaded as the plant's next prior (``PUT /prior``
  with ``If-Match``): the prior of cycle k+1 is what the robot saw in cycle k, never the ground
  truth.

**Sensing and fusion** (:class:`tpvp.sim.world.Sensing`). The robot's camera is ``ideal`` (exact
depth images at the camera's resolution, the default), ``realistic`` (the camera preset's stereo
noise and flying pixels) or ``points`` (the simulator behind the paper's numbers: the true
plant's voxels a view sees); each reported pose may be off (``pose_error`` per capture and a
``hand_eye_error`` fixed for the plant's season). With ``fusion="tsdf"`` (the default) every
capture is sent to the service as a depth frame of the cycle's *scan*, the next-best views,
registrations and plans use the scan (fused by the service: pose refinement and one TSDF
surface), and the scan's fused model becomes the next prior; with ``fusion="union"`` (the
earlier behaviour, kept to compare) the reported points of every capture are voxelised at the
ground truth's resolution and sent as clouds. The coverage is always scored on what the true
camera saw.

**Each cycle at its plant's scale.** The service plans every cycle at the plant scale of that
cycle's prior (``plant_scale`` ``"auto"``), and the simulated world follows the plant as well: its
ground truth is voxelised at the paper's 2 mm times the cycle's plant scale (the plant's largest
distance from its centroid / 0.12 m), so coverage is scored at the same relative resolution on
the first small plant as on the grown one. The first cycle's next-best views use one plant scale
measured on the initial scan (:func:`tpvp.scale.resolve_plant_scale`).

Coverage is measured against the ground truth the scanner simulated (docs/method.md#the-simulator-behind-the-published-numbers: observed
ground-truth voxels over those the whole view space can see), movement as the path length over
the scanned views in scanning order (``sphere`` detour metric and straight ``euclidean``).

**One frame for the whole season.** A robot has one world frame and the plant grows inside it,
so every frame of a series is mapped by *one* similarity: the one that puts the *last* (largest)
frame's centroid at the origin and its farthest point at 0.12 m (the paper's scale,
:func:`tpvp.data.series.normalising_similarity`). The view sphere thus fits the grown plant;
earlier plants are smaller and sit lower in it, as in a greenhouse. Normalising each pair on its
own would give each cycle a different frame and make the uploaded prior useless to the next.

A cycle that fails (the service answers an error, a registration is refused, ...) is reported
in the table and the simulation goes on with the next plant: the failed plant's later cycles
would have no valid prior. :mod:`tpvp_scanner.season_report` writes the season's tables, JSON and
``--report`` index page.
"""

from __future__ import annotations

import math
import re
import secrets
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from tpvp.cycle import MAX_CLOSED_LOOP_PLANS
from tpvp.data.series import PlantSeries, Similarity, normalising_similarity
from tpvp.metrics import PAPER_DETOUR_RADIUS, chamfer_distance, expected_coverage, movement_cost, surface_coverage
from tpvp.raycast import voxelize
from tpvp.scale import PAPER_PLANT_RADIUS, plant_radius, resolve_plant_scale
from tpvp.sim.camera import camera_from
from tpvp.sim.scanner import GROUND_TRUTH_VOXEL
from tpvp.sim.sensor import PoseError
from tpvp.sim.world import Capture, Sensing, World
from tpvp.viewspace import PAPER_INITIAL_VIEWS, PAPER_VIEW_RADIUS, ViewSpace, by_name, rotate_z

from tpvp_client.client import Client
from tpvp_client.models import ViewSpaceSpec
from tpvp_scanner.season_report import cycle_page_name, json_ready, summarise

__all__ = [
    "SimulationOptions",
    "CycleResult",
    "SimulationReport",
    "planner_config",
    "series_frame",
    "simulate",
    "simulate_series",
]

Progress = Callable[[str], None]


@dataclass(frozen=True)
class SimulationOptions:
    """Knobs of the simulated season (defaults: the paper's hemisphere setting)."""

    view_space: str = "hemisphere"
    """``"hemisphere"`` (with the occluding table, docs/method.md#the-simulator-behind-the-published-numbers) or ``"sphere"`` (no table)."""
    n_views: int | None = None
    """Views in the view space (paper: 32 hemisphere, 63 sphere)."""
    radius: float = PAPER_VIEW_RADIUS
    """View-sphere radius, metres (paper 0.4)."""
    rotations: tuple[float, ...] = (0.0,)
    """Rotations of the plant about the vertical axis, degrees; each one is a separate plant."""
    initial_view: str = "near_horizontal"
    """A key of ``PAPER_INITIAL_VIEWS`` (near_horizontal / oblique / near_top) or a view id."""
    noise_std: float = 0.0
    """Depth noise of the simulated camera along each ray, metres."""
    dropout: float = 0.0
    """Probability that a seen point is lost, [0, 1)."""
    seed: int = 0
    first_cycle_views: int | None = None
    """View budget of the first cycle, initial view included (None: the planner's
    ``first_cycle.max_views``)."""
    gain_stop: float | None = None
    """The first cycle stops when an NBV's gain is at most this fraction of the first NBV's gain
    (None: the planner's ``first_cycle.gain_threshold``)."""
    max_cycles: int | None = None
    """Only the first ``max_cycles`` frames of each series (from ``start_frame``)."""
    start_frame: int = 0
    """The season starts at this frame of each series (0: the first); the series' one similarity
    still comes from its last frame, so the plant keeps its size in the season's frame."""
    path_metric: str = "sphere"
    """Metric the service orders the planned views by (``"sphere"`` or ``"euclidean"``)."""
    fuse_voxel: float | None = None
    """Voxel edge the fused scans are reduced to before upload, metres (None: the simulated
    scanner's own resolution, 2 mm x the cycle's plant scale)."""
    camera: str = "paper"
    """Camera preset of the simulated scanner, sent with every NBV and plan."""
    profile: str | None = "fine"
    """Planner profile sent with every registration and plan (None: the service's default,
    also ``fine``, as ``tpvp bench``: what the season targets were measured with)."""
    redundancy: int | None = None
    """Views each surface voxel must be seen by for the plan to count it covered, sent as the
    planner's ``setcover.redundancy`` (None: the profile's, 1). 2 makes a plan robust to a
    scanner that loses points of a view (``dropout``), at the price of more views."""
    deterministic: bool = False
    """Plan reproducibly: the set cover's CP-SAT on one worker, its search interleaved and
    limited by CP-SAT's deterministic time, the local search and the path without the clock
    (``setcover.deterministic``, ``path.deterministic``), so the same season gives the same
    table under any machine load (``tpvp demo``'s default)."""
    replans: int = 2
    """Closed-loop re-plans of a planned cycle: after the planned views are scanned, register the
    prior onto all the cycle's fused scans, plan again with every scanned view visited and scan
    the views it adds; at most this many times, fewer when a plan adds none (0: one plan only)."""
    plant_prefix: str = "sim"
    """Plant ids are ``<prefix>-<run token>-<series>-r<rotation>``."""
    sensor: str = "ideal"
    """The robot's camera: ``ideal``, ``realistic`` or ``points`` (:mod:`tpvp.sim.world`)."""
    pose_error: PoseError = PoseError()
    """Random error of every reported camera pose (root mean square, metres and degrees)."""
    hand_eye_error: PoseError = PoseError()
    """A hand-eye offset of the reported poses, fixed for a plant's season."""
    oracle: bool = True
    """Per planned cycle, also solve the set cover on the cycle's true plant from the same initial
    view at the coverage the cycle reached (``oracle_equal_views``): how far the season is from
    the fewest views that see as much."""
    fusion: str = "tsdf"
    """How a cycle's captures become its observation and next prior: ``tsdf`` (depth frames in
    a scan the service fuses) or ``union`` (the captures' points voxelised, the earlier way)."""

    def __post_init__(self) -> None:
        if self.view_space not in ("hemisphere", "sphere"):
            raise ValueError(f"view_space must be 'hemisphere' or 'sphere', got {self.view_space!r}")
        if self.first_cycle_views is not None and self.first_cycle_views < 2:
            raise ValueError(f"first_cycle_views must be >= 2, got {self.first_cycle_views}")
        if self.gain_stop is not None and not 0.0 <= self.gain_stop < 1.0:
            raise ValueError(f"gain_stop must be in [0, 1), got {self.gain_stop}")
        if isinstance(self.start_frame, bool) or not isinstance(self.start_frame, int) or self.start_frame < 0:
            raise ValueError(f"start_frame must be an integer >= 0, got {self.start_frame!r}")
        if self.max_cycles is not None and self.max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {self.max_cycles}")
        if self.path_metric not in ("sphere", "euclidean"):
            raise ValueError(f"path_metric must be 'sphere' or 'euclidean', got {self.path_metric!r}")
        if self.fuse_voxel is not None and not self.fuse_voxel > 0:
            raise ValueError(f"fuse_voxel must be positive, got {self.fuse_voxel}")
        if isinstance(self.replans, bool) or not isinstance(self.replans, int) or self.replans < 0:
            raise ValueError(f"replans must be an integer >= 0, got {self.replans!r}")
        planner_config(self.profile, self.redundancy, self.deterministic)  # ValueError for a bad redundancy
        camera_from(self.camera)  # ValueError for an unknown preset
        if self.fusion not in ("tsdf", "union"):
            raise ValueError(f"fusion must be 'tsdf' or 'union', got {self.fusion!r}")
        if self.fusion == "tsdf" and self.sensor == "points":
            raise ValueError("the points sensor returns no depth images to fuse: use fusion 'union' with it")
        self.sensing()  # ValueError for a bad sensor, camera or noise

    def sensing(self) -> Sensing:
        """The simulated robot's sensing."""
        return Sensing(sensor=self.sensor, camera=self.camera, noise_std=self.noise_std, dropout=self.dropout,
                       pose_error=self.pose_error, hand_eye_error=self.hand_eye_error, seed=self.seed)

    def planner_config(self) -> dict[str, Any] | None:
        """The planner config sent with every registration and plan (None: the service's default)."""
        return planner_config(self.profile, self.redundancy, self.deterministic)

    def build_view_space(self) -> ViewSpace:
        return by_name(self.view_space, n=self.n_views, radius=self.radius)

    def first_cycle_rule(self) -> tuple[int, float]:
        """``(view budget, gain fraction)`` of the first cycle, defaults from the planner config."""
        from tpvp.cycle import FirstCycleConfig

        default = FirstCycleConfig()
        budget = default.max_views if self.first_cycle_views is None else self.first_cycle_views
        return budget, default.gain_threshold if self.gain_stop is None else self.gain_stop

    def initial_view_id(self, view_space: ViewSpace) -> str:
        view_id = PAPER_INITIAL_VIEWS.get(self.initial_view, self.initial_view)
        view_space.index(view_id)  # ValueError when not in the space
        return view_id


def planner_config(profile: str | None, redundancy: int | None, deterministic: bool = False) -> dict[str, Any] | None:
    """The planner config a simulated scanner sends: the profile and, when given, the set
    cover's redundancy and the reproducible solver settings (None when none is given: the
    service's default)."""
    from tpvp.setcover import MAX_REDUNDANCY

    if redundancy is not None and (isinstance(redundancy, bool) or not isinstance(redundancy, int)
                                   or not 1 <= redundancy <= MAX_REDUNDANCY):
        raise ValueError(f"redundancy must be an integer in [1, {MAX_REDUNDANCY}], got {redundancy!r}")
    config: dict[str, Any] = {} if profile is None else {"profile": profile}
    if redundancy is not None:
        config["setcover"] = {"redundancy": redundancy}
    if deterministic:
        config["setcover"] = {**config.get("setcover", {}), "deterministic": True, "num_workers": 1}
        config["path"] = {"deterministic": True}
    return config or None


@dataclass(frozen=True)
class CycleResult:
    """One row of the season table. Lengths in metres unless the name says mm; times seconds."""

    plant_id: str
    series: str
    rotation: float
    cycle: int
    frame: str
    kind: str  # "first" (NBV only, no prior) or "planned"
    status: str  # "ok" or "failed"
    error: str | None = None
    views: int = 0  # views scanned, initial and NBV included
    view_ids: tuple[str, ...] = ()
    coverage: float = math.nan  # fraction of the space-visible ground truth observed, [0, 1]
    # expected coverage under the scanner's dropout: of the cycle's views, and of every view of the
    # space captured once (the most any plan can expect); both 1 - dropout ** k averaged over voxels
    expected_coverage: float = math.nan
    coverage_ceiling: float = math.nan
    movement: float = math.nan  # sphere-detour path length over the scanned views in order
    movement_euclidean: float = math.nan
    planner_seconds: float = math.nan  # register + plan calls (planned) / NBV calls (first)
    nbv_seconds: float = math.nan
    server_seconds: float = math.nan  # the service's own timing of register + plan
    registration_chamfer_mm: float = math.nan  # warped prior to observation, after (server)
    registration_chamfer_before_mm: float = math.nan
    approximation_chamfer_gt_mm: float = math.nan  # approximation to the ground truth
    predicted_coverage: float = math.nan  # of the cycle's last plan
    replans: int = 0  # re-plans sent after the first plan (planned cycles)
    replan_views: int = 0  # views the re-plans added
    midway_plans: int = 0  # plans made within the first plan (its replan_after; profile closed_loop)
    coverage_before_replan: float = math.nan  # measured after the first plan's views
    first_predicted_coverage: float = math.nan  # of the first plan
    solver_status: str | None = None
    plant_scale: float = math.nan  # the plan's (planned) or the first cycle's NBV scale
    fused_points: int = 0  # points of the cycle's fused model, uploaded as the next prior
    prior_to_truth_mm: float = math.nan  # that model's mean distance to the true plant
    pose_correction_mm: float = math.nan  # mean correction of the cycle's frame poses (tsdf fusion)
    pose_correction_deg: float = math.nan
    fusion_thickness_mm: float = math.nan  # residual thickness of the fused model
    fusion_seconds: float = math.nan  # the service's seconds for fusing the cycle's frames
    registration_confidence: float = math.nan  # of the cycle's last registration
    # views of the set cover on the cycle's true plant from the same initial view reaching the
    # coverage the cycle reached, initial view included (planned cycles; options.oracle)
    oracle_equal_views: float = math.nan
    wall_seconds: float = math.nan


@dataclass(frozen=True)
class SimulationReport:
    options: SimulationOptions
    cycles: tuple[CycleResult, ...]
    seconds: float
    server: str

    def to_json(self) -> dict[str, Any]:
        return json_ready({
            "server": self.server,
            "seconds": self.seconds,
            "options": asdict(self.options),
            "cycles": [asdict(c) for c in self.cycles],
            "summary": summarise(self.cycles),
        })


# -- frames -----------------------------------------------------------------------------------


def series_frame(series: PlantSeries, *, radius: float = 0.12) -> Similarity:
    """The one similarity of a whole series: its last frame's centroid to the origin, farthest
    point at ``radius`` metres (see the module docstring)."""
    return normalising_similarity(series.frames[-1].load(), radius=radius)


def plant_id_for(prefix: str, token: str, series: str, rotation: float) -> str:
    raw = f"{prefix}-{token}-{series}-r{rotation:g}"
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", raw)
    return safe[:64] if safe[:1].isalnum() else ("p" + safe)[:64]


# -- one plant --------------------------------------------------------------------------------


class _World:
    """The simulated truth of one cycle (a :class:`tpvp.sim.world.World`) and its visibility."""

    def __init__(self, world: World, view_space: ViewSpace, fuse_voxel: float):
        self.world = world
        self.visibility = world.visibility(view_space)
        self.fuse_voxel = fuse_voxel

    @property
    def points(self) -> np.ndarray:
        return self.world.points

    def capture(self, view) -> Capture:
        return self.world.capture(view)

    def coverage(self, captures: Sequence[Capture]) -> float:
        ids = np.concatenate([c.voxel_ids for c in captures]) if captures else np.zeros(0, np.int64)
        return surface_coverage(ids, self.visibility)

    def expected(self, view_space: ViewSpace, view_ids: Sequence[str] | None = None) -> float:
        """Expected coverage of capturing ``view_ids`` (default every view) once each."""
        rows = None if view_ids is None else [view_space.index(v) for v in view_ids]
        return expected_coverage(self.visibility, self.world.scanner.dropout, rows)

    def distance_to_truth(self, points: np.ndarray) -> float:
        """Mean distance of ``points`` to the true plant's points, metres."""
        from tpvp.neighbours import Neighbours

        return float(np.mean(Neighbours(self.world.points).query(points)[0]))


def oracle_equal_views(visibility, view_space: ViewSpace, initial: str, coverage: float,
                       profile: str | None = None) -> int:
    """The equal-coverage oracle: views of the set cover on the true plant's ``visibility`` from
    the ``initial`` view reaching ``coverage`` of what the space sees, ``initial`` included (the
    profile's solver time limit, one worker and a fixed seed, so a season's oracle repeats)."""
    from tpvp.cycle import PlannerConfig, get_profile
    from tpvp.setcover import solve_set_cover

    solver = (get_profile(profile) if profile else PlannerConfig()).setcover
    cover = solve_set_cover(visibility, visited=[view_space.index(initial)], target_coverage=coverage,
                            time_limit_s=solver.time_limit_s, num_workers=1, deterministic=True)
    return 1 + len(cover.views)


def fuse_union(captures: Sequence[Capture], voxel: float) -> np.ndarray:
    """The union of the captures' reported points, voxelised (fusion ``union``)."""
    points = np.vstack([c.points for c in captures if len(c.points)])
    return voxelize(points, voxel)


def _movement(view_space: ViewSpace, ids: Sequence[str], metric: str) -> float:
    positions = np.array([view_space.get(i).position for i in ids])
    return movement_cost(positions, metric=metric, center=view_space.center, radius=PAPER_DETOUR_RADIUS)


@dataclass
class _Plant:
    client: Client
    plant_id: str
    series: PlantSeries
    rotation: float
    similarity: Similarity
    options: SimulationOptions
    view_space: ViewSpace
    spec: ViewSpaceSpec
    progress: Progress
    etag: str | None = None
    report: Path | None = None  # write one 3D page per cycle here (``tpvp simulate --report``)
    prior: np.ndarray | None = None  # the prior uploaded last (the previous cycle's fusion)
    scan_id: str | None = None  # the cycle's scan (fusion "tsdf")

    def __post_init__(self) -> None:
        import zlib

        self.sensing = self.options.sensing()
        # one hand-eye offset for the plant's whole season
        self.poses = self.sensing.pose_model(zlib.crc32(f"{self.series.name} {self.rotation:g}".encode()))

    @property
    def tsdf(self) -> bool:
        return self.options.fusion == "tsdf"

    def world(self, index: int) -> _World:
        points = rotate_z(self.similarity.apply(self.series.frames[index].load()), self.rotation)
        # the paper's 2 mm ground truth at this cycle's plant scale
        voxel = GROUND_TRUTH_VOXEL * plant_radius(points) / PAPER_PLANT_RADIUS
        world = World(points, self.sensing, voxel_size=voxel, table=self.options.view_space == "hemisphere",
                      poses=self.poses, seed=self.options.seed + 1000 * index)
        return _World(world, self.view_space, self.options.fuse_voxel or voxel)

    def start_cycle(self, cycle: int) -> None:
        """A new scan for the cycle's frames (fusion ``tsdf``)."""
        if self.tsdf:
            self.scan_id = self.client.create_scan(self.plant_id, camera=self.options.camera,
                                                   label=f"cycle {cycle}").id

    def capture(self, world: _World, view_id: str) -> Capture:
        """Capture a view; with fusion ``tsdf`` its frame goes to the cycle's scan at once."""
        capture = world.capture(self.view_space.get(view_id))
        if self.tsdf:
            frame = capture.frame
            self.client.add_frame(self.plant_id, self.scan_id, frame.depth, position=frame.pose.position,
                                  orientation=frame.pose.orientation, view_id=view_id)
        return capture

    def observation(self, world: _World, captures: Sequence[Capture]) -> dict[str, Any]:
        """The keyword a call takes the cycle's observation by: the scan, or the captures' union."""
        return {"scan_id": self.scan_id} if self.tsdf else {"observation": fuse_union(captures, world.fuse_voxel)}

    def fused(self, world: _World, captures: Sequence[Capture]) -> tuple[np.ndarray, Any]:
        """The cycle's model so far: ``(points, fusion summary or None)``."""
        if not self.tsdf:
            return fuse_union(captures, world.fuse_voxel), None
        fusion = self.client.fuse_scan(self.plant_id, self.scan_id)
        return self.client.download_scan_model(self.plant_id, self.scan_id), fusion

    def upload(self, fused: np.ndarray, label: str) -> None:
        """The cycle's model becomes the plant's next prior (the scan itself with fusion ``tsdf``)."""
        source = {"scan_id": self.scan_id} if self.tsdf else {"points": fused}
        version = self.client.put_prior(
            self.plant_id, **source, label=label, if_match=self.etag, create_only=self.etag is None
        )
        self.etag = version.etag
        self.prior = fused

    def first_cycle(self, world: _World) -> dict[str, Any]:
        """No prior: next-best views by information gain until the gain fades or the budget ends
        (the stopping rule of :func:`tpvp.cycle.first_cycle`, with the service choosing)."""
        o = self.options
        budget, gain_stop = o.first_cycle_rule()
        first = o.initial_view_id(self.view_space)
        captures = [self.capture(world, first)]
        visited = [first]
        first_gain: float | None = None
        nbv_seconds = 0.0
        # one grid for the whole cycle, from the first view's model (no flying pixels in it)
        scale = resolve_plant_scale("auto", None, self.fused(world, captures)[0])
        while len(visited) < min(budget, len(self.view_space)):
            t0 = time.perf_counter()
            choice = self.client.nbv(
                self.plant_id, view_space=self.spec, visited=visited, method="information_gain", camera=o.camera,
                plant_scale=scale, **self.observation(world, captures),
            )
            nbv_seconds += time.perf_counter() - t0
            first_gain = choice.gain if first_gain is None else first_gain
            if choice.gain <= 0 or choice.gain <= gain_stop * first_gain:
                break
            visited.append(choice.view.id)
            captures.append(self.capture(world, choice.view.id))
            self.progress(f"    nbv {len(visited)}: view {choice.view.id} (gain {choice.gain:.0f})")
        return {"scans": captures, "visited": visited, "nbv_seconds": nbv_seconds, "planner_seconds": nbv_seconds,
                "plant_scale": scale}

    def planned_cycle(self, world: _World) -> dict[str, Any]:
        """Initial view, NBV, register, plan with path, scan the plan in order."""
        o = self.options
        first = o.initial_view_id(self.view_space)
        scans = [self.capture(world, first)]
        t0 = time.perf_counter()
        choice = self.client.nbv(self.plant_id, view_space=self.spec, visited=[first], method="prior_guided",
                                 camera=o.camera, **self.observation(world, scans))
        nbv_seconds = time.perf_counter() - t0
        nbv_id = choice.view.id
        scans.append(self.capture(world, nbv_id))

        t0 = time.perf_counter()
        config = o.planner_config()
        reg, plan = self.register_and_plan(world, scans, [first, nbv_id], config)
        planner_seconds = time.perf_counter() - t0
        planned = [v for v in _path_order(plan) if v not in (first, nbv_id)]
        self.progress(
            f"    nbv {nbv_id}; registered {reg.chamfer_before * 1e3:.2f} -> {reg.chamfer_after * 1e3:.2f} mm; "
            f"plan {len(planned)} views ({plan.solver_status}, predicted {plan.predicted_coverage:.1%})"
        )
        first_plan, first_reg, visited = plan, reg, [first, nbv_id]
        observation = self.fused(world, scans)[0] if self.report is not None else None  # for the page
        midway = 0
        # The closed loop within the plan (profile closed_loop): capture the plan's first
        # `replan_after` views, then plan again from every scan, until a plan is captured whole.
        while plan.replan_after is not None and midway + 1 < MAX_CLOSED_LOOP_PLANS:
            take = planned[:plan.replan_after]
            self.scan_views(world, scans, visited, take)
            plan, planned, seconds, reg = self.plan_from_scans(world, scans, visited, config)
            planner_seconds += seconds
            midway += 1
            self.progress(f"    captured {len(take)}, plan again: {len(planned)} views "
                          f"(predicted {plan.predicted_coverage:.1%})")
        self.scan_views(world, scans, visited, planned)
        approximation = self.client.download_approximation(self.plant_id, first_reg.id)
        page = None if self.report is None else self.planned_page(observation, first_plan, approximation,
                                                                  [first, nbv_id])
        first_predicted, coverage_before = first_plan.predicted_coverage, world.coverage(scans)
        loop = self.replan(world, scans, visited, config)
        planner_seconds += loop["seconds"]
        plan = loop["plan"] or plan
        reg = loop["registration"] or reg
        return {
            "page": page,
            "scans": scans,
            "visited": visited,
            "replans": loop["replans"],
            "replan_views": loop["views"],
            "midway_plans": midway,
            "coverage_before_replan": coverage_before,
            "first_predicted_coverage": first_predicted,
            "nbv_seconds": nbv_seconds,
            "planner_seconds": planner_seconds,
            "server_seconds": float(reg.seconds.get("total", math.nan)) + float(plan.stage_seconds.get("total", math.nan)),
            "registration_chamfer_mm": reg.chamfer_after * 1e3,
            "registration_chamfer_before_mm": reg.chamfer_before * 1e3,
            "registration_confidence": _confidence(first_reg),
            "approximation_chamfer_gt_mm": chamfer_distance(approximation, world.points) * 1e3,
            "predicted_coverage": plan.predicted_coverage,
            "solver_status": plan.solver_status,
            "plant_scale": plan.plant_scale if plan.plant_scale is not None else math.nan,
        }

    def register_and_plan(self, world: _World, captures: Sequence[Capture], visited: list[str],
                          config: Any) -> tuple[Any, Any]:
        """Register the stored prior onto the cycle's observation so far and plan from it with
        ``visited`` scanned, starting at the last of them: ``(registration, plan with path)``."""
        o = self.options
        reg = self.client.register(self.plant_id, config=config, **self.observation(world, captures))
        plan = self.client.plan(
            self.plant_id, self.spec, registration_id=reg.id, visited=visited, config=config,
            current_view=visited[-1], include_path=True, path_metric=o.path_metric, camera=o.camera,
        )
        return reg, plan

    def replan(self, world: _World, scans: list[Capture], visited: list[str], config: Any) -> dict[str, Any]:
        """The closed loop: register the prior onto all of the cycle's observation, plan with every
        scanned view visited, scan the views the plan adds (in path order, from the last view);
        up to ``options.replans`` times, stopping when a plan adds nothing. ``scans`` and
        ``visited`` grow in place."""
        o = self.options
        done, added, seconds, plan, reg = 0, 0, 0.0, None, None
        while done < o.replans:
            plan, new, took, reg = self.plan_from_scans(world, scans, visited, config)
            seconds += took
            done += 1
            self.progress(f"    re-plan {done}: {len(new)} more views (predicted {plan.predicted_coverage:.1%})")
            self.scan_views(world, scans, visited, new)
            added += len(new)
            if not new:
                break
        return {"replans": done, "views": added, "seconds": seconds, "plan": plan, "registration": reg}

    def plan_from_scans(self, world: _World, scans: list[Capture], visited: list[str],
                        config: Any) -> tuple[Any, list[str], float, Any]:
        """Register the prior onto every scan of the cycle so far and plan with ``visited``
        scanned: ``(plan, the views it adds in path order, seconds of both calls, registration)``."""
        t0 = time.perf_counter()
        reg, plan = self.register_and_plan(world, scans, visited, config)
        seen = set(visited)
        return plan, [v for v in _path_order(plan) if v not in seen], time.perf_counter() - t0, reg

    def scan_views(self, world: _World, scans: list[Capture], visited: list[str], view_ids: Sequence[str]) -> None:
        """Capture ``view_ids`` in order; ``scans`` and ``visited`` grow in place."""
        for view_id in view_ids:
            scans.append(self.capture(world, view_id))
        visited += view_ids

    def planned_page(self, observation: np.ndarray, plan: Any, approximation: np.ndarray, visited: list[str]) -> str:
        """The 3D page of a planned cycle: the plan as the service returned it, the clouds this
        client sent and downloaded (P~ is the approximation's first rows, one per prior point)."""
        from tpvp.viewer import approximation_layers, plan_scene, stored_plan_page

        clouds, missing = approximation_layers(approximation, observation, warped_points=len(self.prior))
        clouds["prior"] = self.prior
        scene = plan_scene(self.view_space, visited=visited, current_view=visited[-1],
                           path_metric=self.options.path_metric, sphere_radius=PAPER_DETOUR_RADIUS)
        return stored_plan_page(plan.model_dump(mode="json"), scene, title=f"{self.plant_id}: plan {plan.id}",
                                clouds=clouds, missing=missing, plotly_js="directory")

    def first_page(self, fused: np.ndarray, visited: list[str], cycle: int) -> str:
        """The 3D page of a first cycle: the next-best views taken and their fused scans."""
        from tpvp.viewer import viewer_page

        return viewer_page(title=f"{self.plant_id}: cycle {cycle}, next-best views only (no prior yet)",
                           clouds={"observation": fused}, missing={"prior": "first cycle: no prior yet"},
                           figures={"views taken": str(len(visited))}, candidates=list(self.view_space),
                           visited=visited, path_metric=self.options.path_metric, center=self.view_space.center,
                           sphere_radius=PAPER_DETOUR_RADIUS, plotly_js="directory")

    def run(self) -> list[CycleResult]:
        start = self.options.start_frame
        if start >= len(self.series.frames):
            raise ValueError(f"series {self.series.name} has {len(self.series.frames)} frames: it cannot start at "
                             f"frame {start + 1}")
        stop = None if self.options.max_cycles is None else start + self.options.max_cycles
        frames = self.series.frames[start:stop]
        rows: list[CycleResult] = []
        for index, frame in enumerate(frames, start=start):
            cycle = index - start + 1
            kind = "first" if self.etag is None else "planned"
            self.progress(f"  [{self.plant_id}] cycle {cycle}/{len(frames)} ({frame.name}, {kind})")
            base = dict(plant_id=self.plant_id, series=self.series.name, rotation=self.rotation,
                        cycle=cycle, frame=frame.name, kind=kind)
            t0 = time.perf_counter()
            try:
                world = self.world(index)
                self.start_cycle(cycle)
                out = self.first_cycle(world) if kind == "first" else self.planned_cycle(world)
                scans, visited, page = out.pop("scans"), out.pop("visited"), out.pop("page", None)
                fused, fusion = self.fused(world, scans)
                if self.report is not None:
                    (self.report / cycle_page_name(self.plant_id, cycle)).write_text(
                        page or self.first_page(fused, visited, cycle), encoding="utf-8")
                self.upload(fused, label=f"cycle {cycle} {frame.name}")
                coverage = world.coverage(scans)
                if kind == "planned" and self.options.oracle and coverage > 0:
                    out["oracle_equal_views"] = float(oracle_equal_views(
                        world.visibility, self.view_space, visited[0], coverage, self.options.profile))
                row = CycleResult(
                    **base, status="ok", views=len(visited), view_ids=tuple(visited),
                    coverage=coverage, expected_coverage=world.expected(self.view_space, visited),
                    coverage_ceiling=world.expected(self.view_space),
                    movement=_movement(self.view_space, visited, "sphere"),
                    movement_euclidean=_movement(self.view_space, visited, "euclidean"),
                    fused_points=len(fused), prior_to_truth_mm=world.distance_to_truth(fused) * 1e3,
                    **_fusion_signals(fusion), wall_seconds=time.perf_counter() - t0, **out,
                )
            except Exception as exc:  # noqa: BLE001 - reported in the table; the next plant goes on
                rows.append(CycleResult(**base, status="failed", error=f"{type(exc).__name__}: {exc}",
                                        wall_seconds=time.perf_counter() - t0))
                self.progress(f"    FAILED: {type(exc).__name__}: {exc}")
                break
            rows.append(row)
            self.progress(
                f"    {row.views} views, coverage {row.coverage:.2%}, movement {row.movement:.2f} m, "
                f"{row.wall_seconds:.1f} s"
            )
        return rows


def _fusion_signals(fusion: Any) -> dict[str, float]:
    """The per-cycle signals of a scan's fusion (none for the union)."""
    if fusion is None:
        return {}
    return {"pose_correction_mm": float(fusion.pose_correction_mm["mean"]),
            "pose_correction_deg": float(fusion.pose_correction_deg["mean"]),
            "fusion_thickness_mm": float(fusion.thickness_mm),
            "fusion_seconds": float(fusion.seconds.get("total", math.nan))}


def _confidence(registration: Any) -> float:
    value = getattr(registration, "confidence", None)
    return math.nan if value is None else float(value)


def _path_order(plan: Any) -> list[str]:
    ids = plan.view_ids
    if plan.path is None:
        return ids
    chosen = set(ids)
    ordered = [v for v in plan.path.order if v in chosen]
    return ordered + [v for v in ids if v not in set(ordered)]


def quiet(message: str) -> None:
    """The default progress sink: nothing (the CLI passes one that writes to stderr)."""


def simulate_series(
    client: Client,
    series: PlantSeries,
    options: SimulationOptions = SimulationOptions(),
    *,
    token: str | None = None,
    progress: Progress | None = None,
    report: str | Path | None = None,
) -> list[CycleResult]:
    """Every cycle of one series for every rotation of ``options`` (one plant each); with
    ``report`` one 3D page per cycle is written into that directory."""
    progress = progress or quiet
    token = token or secrets.token_hex(3)
    view_space = options.build_view_space()
    spec = ViewSpaceSpec.from_views(view_space)
    similarity = series_frame(series)
    rows: list[CycleResult] = []
    for rotation in options.rotations:
        plant = _Plant(
            client, plant_id_for(options.plant_prefix, token, series.name, rotation), series,
            float(rotation), similarity, options, view_space, spec, progress,
            report=None if report is None else Path(report),
        )
        rows += plant.run()
    return rows


def simulate(
    client: Client,
    series_list: Sequence[PlantSeries],
    options: SimulationOptions = SimulationOptions(),
    *,
    progress: Progress | None = None,
    report: str | Path | None = None,
) -> SimulationReport:
    """The season of every series in ``series_list``; a failed plant does not stop the others.

    With ``report`` (a directory) one 3D page per cycle is written there as it is played;
    :func:`tpvp_scanner.season_report.write_report` adds the index page and the season chart."""
    progress = progress or quiet
    token = secrets.token_hex(3)
    t0 = time.perf_counter()
    rows: list[CycleResult] = []
    for series in series_list:
        progress(f"plant series {series.name}: {len(series)} frames")
        try:
            rows += simulate_series(client, series, options, token=token, progress=progress, report=report)
        except Exception as exc:  # noqa: BLE001 - e.g. an unreadable series: report, go on
            rows.append(CycleResult(plant_id="-", series=series.name, rotation=0.0, cycle=0, frame="-",
                                    kind="-", status="failed", error=f"{type(exc).__name__}: {exc}"))
            progress(f"  FAILED: {type(exc).__name__}: {exc}")
    server = "in-process" if client.is_local else str(client.base_url)
    return SimulationReport(options, tuple(rows), time.perf_counter() - t0, server)
