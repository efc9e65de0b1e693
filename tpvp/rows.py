"""Crop rows: several plants planned in one robot pass.

In a greenhouse the plants stand in rows and a robot on a rail (or a mobile base) scans a row
segment at a time; neighbours occlude each other. A row cycle plans every plant of the segment
at once from each plant's previous-cycle model:

1. split the row observation per plant (:func:`split_observation`): every point goes to the
   plant whose prior has the nearest point, and a point farther than ``split_distance`` (x the
   plant's scale) from every prior belongs to no plant and is ignored (a stake, the floor, a
   plant outside the segment);
2. register and inflate each plant's prior onto its own share, at its own plant scale, the
   plants in parallel threads (:func:`tpvp.cycle.register_and_inflate`);
3. one visibility over the union of the approximations, at the finest plant's voxel size: every
   plant occludes the others; each surface voxel belongs to the plant whose approximation is
   nearest to it;
4. one set cover in which each plant's surface voxels must reach that plant's coverage target
   (``config.target_coverage``, default :data:`ROW_TARGET_COVERAGE`, for every plant; None:
   ``config.planner.setcover.target_coverage``), within what the row's time budget
   (``time_budget_s``) leaves after the stages before it;
5. one path through the chosen views: the shortest Euclidean open path, or with
   ``monotone=True`` the views in order along the row axis (a rail robot moving one way).

The row's observation is its initial views plus one next-best view chosen for the whole row
(:func:`row_next_best_view`, prior-guided over every plant's prior).

:func:`row_view_space` builds the candidates: a Poisson-disk sample in an oriented box around
the row segment (:func:`tpvp.viewspace.box`, both sides or one, height bands) with every view
looking across the row, at the nearest point of the row's centre line.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tpvp.cycle import PlannerConfig, plant_scale_of, register_and_inflate, replan_after
from tpvp.data.readers import validate_points
from tpvp.nbv import VOXEL_SIZE, NBVChoice, _check_voxel, _choose, _unvisited
from tpvp.neighbours import Neighbours
from tpvp.path import PathConfig, Route, route_through
from tpvp.raycast import VoxelScene, voxelize
from tpvp.scale import resolve_plant_scale
from tpvp.setcover import CoverResult, solve_set_cover
from tpvp.sim.camera import Camera, camera_from, check_reach
from tpvp.viewspace import HeightBand, View, ViewSpace, box, check_plan_request, look_at, repeated_ids
from tpvp.visibility import compute_visibility

__all__ = [
    "REPLAN_OVERRIDES",
    "ROW_TARGET_COVERAGE",
    "RowConfig",
    "RowPlan",
    "RowPlant",
    "nearest_plant",
    "plan_row",
    "row_axis",
    "row_next_best_view",
    "row_view_space",
    "split_observation",
]

#: Planner overrides of a row planned again within its cycle, from every scan so far with every
#: scanned view visited: no inflation, because the scans now show what grew, and growth
#: candidates around so much observed surface would only ask for views behind it.
REPLAN_OVERRIDES = {"inflate": False}

STAGES = ("split", "registration", "inflation", "visibility", "setcover", "path", "total")

#: Each plant's default coverage target in a row, a fraction of its coverable surface voxels:
#: higher than one plant's (0.995) because a row's approximations are less sure. The row is seen
#: from one side before planning and its neighbours occlude, so more of each plant is seen by
#: few views, and the voxels the cover leaves for last are those; on the row benchmark (3 and 5
#: real plants, 1000 candidates) 0.998 lifts the mean by 0.2-0.5 points on 3 plants and 0.08-0.39
#: on 5 over 0.995, on four candidate samples (docs/planning.md, "Crop rows", the target sweep).
ROW_TARGET_COVERAGE = 0.998


class RowConfig(BaseModel):
    """Settings of a row cycle: the single-plant planner's, plus the row's own."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    planner: PlannerConfig = Field(
        default_factory=PlannerConfig, description="Settings of every stage, as for one plant; "
        "setcover.target_coverage is each plant's own coverage target when target_coverage is None."
    )
    target_coverage: float | None = Field(
        ROW_TARGET_COVERAGE, gt=0, le=1, description="Each plant's coverage target, a fraction of "
        "its coverable surface voxels (default 0.998, above one plant's: a row's approximations "
        "are less sure); None: planner.setcover.target_coverage."
    )
    split_distance: float = Field(
        0.03, gt=0, description="An observed point farther than this from every plant's prior "
        "belongs to no plant and is ignored, metres at plant scale 1 (x each plant's scale)."
    )
    overlap_distance: float = Field(
        0.004, ge=0, description="Two priors closer than this anywhere overlap and are refused, "
        "metres at plant scale 1 (the surface voxel edge)."
    )
    time_budget_s: float | None = Field(
        10.0, gt=0, description="Wall-clock budget of the whole row plan, seconds: the set cover "
        "gets what the earlier stages left of it less a reserve for the path (at most "
        "planner.setcover.time_limit_s, at least min_setcover_s); None: the set cover gets "
        "planner.setcover.time_limit_s whatever the earlier stages took."
    )
    min_setcover_s: float = Field(
        1.0, gt=0, description="The least time the set cover gets under time_budget_s, seconds "
        "(its greedy warm start and a short solver run)."
    )
    monotone: bool = Field(
        False, description="Order the views along the row axis (a rail robot moving one way) "
        "instead of the shortest Euclidean path."
    )


@dataclass(frozen=True, eq=False)
class RowPlant:
    """One plant of a row: its id, its prior (N, 3) and its position (3,), world frame, metres.

    ``position`` is where the plant stands (its stem's base); the row axis runs through the
    plants' positions."""

    id: str
    prior: np.ndarray
    position: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"plant id must be a non-empty string, got {self.id!r}")
        object.__setattr__(self, "prior", validate_points(self.prior, f"plants[{self.id!r}].prior"))
        position = np.asarray(self.position, dtype=np.float64).reshape(-1)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f"plants[{self.id!r}].position must be 3 finite numbers")
        object.__setattr__(self, "position", position)


@dataclass(frozen=True, eq=False)
class RowPlan:
    """The outcome of one row cycle.

    Attributes:
        views: The views to capture, in path order (visited views not included).
        plant_coverage: Plant id -> fraction of that plant's view-space-visible surface voxels
            the visited and planned views see.
        plant_voxels: Plant id -> its number of surface voxels in the joint visibility.
        predicted_coverage: The same fraction over the whole row.
        solver_status: Set cover status ("optimal", "feasible", "greedy", "trivial").
        path_cost: Euclidean length of the path from the current view through ``views``, metres.
        stage_seconds: Wall-clock seconds per stage (split, registration, inflation,
            visibility, setcover, path, total).
        approximations: Plant id -> (K, 3) its approximation P~+.
        plant_scale: Plant id -> its plant scale.
        ignored_points: Observed points near no plant.
        flags: Warnings, e.g. "registration_low_confidence:<id>", "solver_timeout".
        cover: The set cover result.
        path: The path by view id over the current view (when there is one), then ``views``
            (None for no view or a monotone path).
        replan_after: With the planner's ``replan_fraction``: how many of ``views`` (the first)
            to capture before planning the row again from every scan; None: capture them all.
    """

    views: tuple[View, ...]
    plant_coverage: dict[str, float]
    plant_voxels: dict[str, int]
    predicted_coverage: float
    solver_status: str
    path_cost: float
    stage_seconds: dict[str, float]
    approximations: dict[str, np.ndarray]
    plant_scale: dict[str, float]
    ignored_points: int
    flags: tuple[str, ...]
    cover: CoverResult | None = None
    path: Route | None = None
    replan_after: int | None = None

    @property
    def view_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.views)

    def summary(self, positions: Mapping[str, Sequence[float]]) -> dict:
        """Plain, JSON-ready data: the views (``id``, ``position``, ``orientation``), row and
        per-plant coverage (each plant with its ``positions[id]``, metres), solver status, path
        cost, ignored points, timings and flags."""
        return {
            "views": [v.summary() for v in self.views],
            "predicted_coverage": float(self.predicted_coverage), "solver_status": str(self.solver_status),
            "path_cost": float(self.path_cost), "ignored_points": int(self.ignored_points),
            "stage_seconds": {k: float(v) for k, v in self.stage_seconds.items()}, "flags": list(self.flags),
            "replan_after": self.replan_after,
            "plants": [{"plant_id": i, "position": [float(x) for x in positions[i]],
                        "coverage": float(self.plant_coverage[i]), "voxels": int(self.plant_voxels[i]),
                        "plant_scale": float(self.plant_scale[i])} for i in positions],
        }


def row_axis(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The row's centre point (3,) and horizontal unit axis (3,) through plant ``positions`` (P, 3).

    The axis is the principal direction of the positions in the ground plane, pointing from the
    first plant towards the last; one plant gives world x.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    center = positions.mean(axis=0)
    xy = positions[:, :2] - center[:2]
    if len(positions) < 2 or np.allclose(xy, 0.0):
        return center, np.array([1.0, 0.0, 0.0])
    direction = np.linalg.svd(xy, full_matrices=False)[2][0]
    if np.dot(positions[-1, :2] - positions[0, :2], direction) < 0:
        direction = -direction
    return center, np.array([direction[0], direction[1], 0.0])


def split_observation(observation: np.ndarray, priors: Sequence[np.ndarray],
                      max_distance: Sequence[float] | float) -> tuple[list[np.ndarray], int]:
    """Split a row ``observation (M, 3)`` over the plants' ``priors`` (each (N_i, 3)), metres.

    Rule: a point goes to the plant with the nearest prior point; a point whose nearest prior
    point is farther than that plant's ``max_distance`` (one per plant, or one for all) is
    ignored.

    Returns:
        ``(shares, ignored)``: one (M_i, 3) array per plant, and the number of ignored points.
    """
    observation = validate_points(observation, "observation")
    limits = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (len(priors),))
    owner, distance = nearest_plant(priors, observation)
    near = distance <= limits[owner]
    shares = [observation[near & (owner == i)] for i in range(len(priors))]
    return shares, int((~near).sum())


def row_view_space(
    positions: np.ndarray,
    *,
    width: float,
    height: tuple[float, float],
    margin: float = 0.0,
    side: Literal["both", "left", "right"] = "both",
    aim_z: tuple[float, float] | None = None,
    n: int = 1000,
    bands: Sequence[HeightBand] = (),
    clearance: float = 0.0,
    points: np.ndarray | None = None,
    seed: int = 0,
) -> ViewSpace:
    """Candidate views for a row: Poisson-disk positions in an oriented box around the segment.

    Args:
        positions: (P, 3) the plants' positions, metres; the box is centred on the segment from
            the first to the last plant along :func:`row_axis`.
        width: The box's edge across the row, metres (the views lie within width/2 of the axis).
        height: ``(z_min, z_max)`` world heights of the box, metres.
        margin: Extra length of the box beyond the end plants along the row, metres.
        side: Both sides of the row, or only ``"left"`` / ``"right"`` of the axis.
        aim_z: Heights of the row's centre line that views look at: each view looks at the
            nearest point of the line at its own height clipped into ``aim_z``; default
            ``height``.
        n, bands, clearance, points, seed: As :func:`tpvp.viewspace.box`.

    Returns:
        A :class:`~tpvp.viewspace.ViewSpace` named ``"row"``, centred on the row's centre.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if not len(positions) or not np.all(np.isfinite(positions)):
        raise ValueError("positions must hold at least one finite (x, y, z) position")
    z_min, z_max = (float(v) for v in height)
    if not z_max > z_min:
        raise ValueError(f"height must be (z_min, z_max) with z_min < z_max, got {height!r}")
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    center, axis = row_axis(positions)
    along = (positions - center) @ axis
    length = float(along.max() - along.min()) + 2.0 * float(margin)
    if not length > 0:
        raise ValueError("a row of one plant needs margin > 0")
    mid = center + axis * 0.5 * float(along.max() + along.min())
    mid[2] = 0.5 * (z_min + z_max)
    yaw = float(np.degrees(np.arctan2(axis[1], axis[0])))
    space = box(mid, (length, width, z_max - z_min), yaw_deg=yaw, side=side, n=n, target=mid,
                clearance=clearance, bands=bands, points=points, seed=seed)
    a_lo, a_hi = (z_min, z_max) if aim_z is None else (float(aim_z[0]), float(aim_z[1]))
    views = []
    for v in space:
        foot = mid + axis * float((v.position - mid) @ axis)  # nearest point of the centre line
        foot[2] = np.clip(v.position[2], a_lo, a_hi)
        views.append(View(v.id, v.position, look_at(v.position, foot), v.band))
    return ViewSpace(tuple(views), mid, space.radius, "row")


def row_next_best_view(
    plants: Sequence[RowPlant],
    observation: np.ndarray,
    view_space: ViewSpace,
    visited: Sequence[str],
    *,
    forbidden: Sequence[str] = (),
    camera: Camera | str | Mapping | None = None,
    voxel_size: float = VOXEL_SIZE,
) -> NBVChoice:
    """The row's next-best view: the unvisited view that sees the most not-yet-observed prior
    surface, every plant weighing alike.

    :func:`tpvp.nbv.prior_guided` over the row: every plant's prior (unaligned, last cycle's
    model) and the ``observation (M, 3)`` so far are voxelised at ``voxel_size`` x the finest
    plant's scale into one ray-casting scene (all plants and the observed voxels occlude). A
    prior voxel is *unobserved* when no observation point lies within one voxel edge of its
    centre. A view's gain is the sum over plants of the fraction of that plant's prior voxels
    that are unobserved and that the view sees, so a small plant counts as much as a large one
    and the view goes where the row is least observed. ``forbidden`` views (unreachable poses)
    are never chosen and get no gain.

    Raises:
        ValueError: On no plants, duplicate ids, a row wider than the view space, unknown
            visited or forbidden ids, a bad ``voxel_size`` or a camera that cannot see the row
            from any view.
        PlanningError: When every view is visited or forbidden.
    """
    plants = list(plants)
    _check_plants(plants)
    _check_extent(plants, view_space)
    observation = validate_points(observation, "observation")
    camera = camera_from(camera)
    voxel = _check_voxel(voxel_size) * min(resolve_plant_scale("auto", p.prior) for p in plants)
    views = _unvisited(view_space, visited, forbidden)
    check_reach(camera, np.array([v.position for v in views]), np.vstack([p.prior for p in plants]))
    prior_vox = [voxelize(p.prior, voxel) for p in plants]
    every = np.vstack(prior_vox)
    plant_of = np.repeat(np.arange(len(plants)), [len(v) for v in prior_vox])
    centers, inverse = np.unique(np.vstack([every, voxelize(observation, voxel)]), axis=0, return_inverse=True)
    unobserved = Neighbours(observation).query(every, distance_upper_bound=voxel)[0] > voxel
    weight = np.zeros(len(centers))
    per_voxel = 1.0 / np.array([len(v) for v in prior_vox], dtype=np.float64)
    np.add.at(weight, inverse.reshape(-1)[: len(every)][unobserved], per_voxel[plant_of[unobserved]])
    seen = VoxelScene(centers, voxel).visibility_matrix(views, camera)
    return _choose(views, np.asarray(seen @ weight, dtype=np.float64).ravel())


def plan_row(
    plants: Sequence[RowPlant],
    observation: np.ndarray,
    view_space: ViewSpace,
    *,
    visited: Sequence[str] = (),
    current_view: str | None = None,
    forbidden: Sequence[str] = (),
    view_costs: Mapping[str, float] | None = None,
    config: RowConfig | None = None,
    camera: Camera | str | Mapping | None = None,
) -> RowPlan:
    """Plan one cycle of a crop row: the views that cover every plant to its target.

    Args:
        plants: The row's plants (unique ids, priors in one world frame).
        observation: (M, 3) this cycle's fused scans of the row, metres.
        view_space, visited, current_view, forbidden, view_costs: As
            :func:`tpvp.cycle.plan_cycle`.
        config: Row settings; default :class:`RowConfig`.
        camera: Camera of the visibility stage (a camera, preset name or mapping).

    Raises:
        ValueError: On no plants, duplicate ids, overlapping priors, an observation touching
            no plant (or missing one), a row wider than the view space, and as ``plan_cycle``.
    """
    config = config or RowConfig()
    planner = config.planner
    camera = camera_from(camera)
    t_start = time.perf_counter()
    seconds = dict.fromkeys(STAGES, 0.0)
    flags: list[str] = []
    plants = list(plants)
    _check_plants(plants)
    observation = validate_points(observation, "observation")
    request = check_plan_request(view_space, visited=visited, current_view=current_view, forbidden=forbidden,
                                 view_costs=view_costs)
    start = None if request.start is None else view_space[request.start]
    scales = [plant_scale_of(planner, p.prior) for p in plants]
    _check_overlap(plants, [config.overlap_distance * s for s in scales])
    _check_extent(plants, view_space)

    # 1. Split the observation per plant (nearest prior; points near no plant ignored).
    t = time.perf_counter()
    shares, ignored = split_observation(observation, [p.prior for p in plants],
                                        [config.split_distance * s for s in scales])
    if not any(len(s) for s in shares):
        raise ValueError(f"observation touches no plant: none of its {len(observation)} points lies within "
                         f"split_distance of a prior")
    empty = [p.id for p, s in zip(plants, shares) if not len(s)]
    if empty:
        raise ValueError(f"observation touches no point of plant(s) {', '.join(map(repr, empty))}; "
                         f"capture the row's initial views so that every plant is seen")
    seconds["split"] = time.perf_counter() - t

    # 2. Registration and inflation per plant, each at its own scale, the plants in parallel
    # threads (torch and the k-d trees release the GIL; each registration keeps its own torch
    # thread setting). The stages' wall time is split between the two in proportion to the
    # plants' own registration and inflation seconds.
    t = time.perf_counter()
    workers = max(1, min(len(plants), os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(lambda ps: register_and_inflate(ps[0].prior, ps[1], planner), zip(plants, shares)))
    wall = time.perf_counter() - t
    approximations: dict[str, np.ndarray] = {}
    for plant, approx in zip(plants, results):
        if approx.registration.low_confidence:
            flags.append(f"registration_low_confidence:{plant.id}")
        approximations[plant.id] = approx.points
    own = {stage: sum(a.seconds[stage] for a in results) for stage in ("registration", "inflation")}
    for stage, value in own.items():
        seconds[stage] = wall * value / max(sum(own.values()), 1e-12)

    # 3. One visibility over the union: every plant occludes the others.
    t = time.perf_counter()
    union = np.vstack(list(approximations.values()))
    check_reach(camera, view_space.positions, union)
    fine = min(scales)
    vis = compute_visibility(union, view_space, voxel_size=planner.visibility.voxel_size * fine, camera=camera,
                             min_view_clearance=planner.visibility.min_view_clearance * fine)
    owner, _ = nearest_plant(list(approximations.values()), vis.centers, union)
    seconds["visibility"] = time.perf_counter() - t

    # 4. One set cover, each plant to its own target.
    t = time.perf_counter()
    sc = planner.setcover
    target = sc.target_coverage if config.target_coverage is None else config.target_coverage
    cover = solve_set_cover(vis.matrix, visited=request.visited, forbidden=request.forbidden, costs=request.costs,
                            time_limit_s=_setcover_limit(config, t - t_start), groups=owner,
                            group_targets=[target] * len(plants), **sc.solver_options())
    if cover.timed_out:
        flags.append("solver_timeout")
    seconds["setcover"] = time.perf_counter() - t

    # 5. One path through the chosen views (Euclidean; or monotone along the row).
    t = time.perf_counter()
    chosen = [view_space[i] for i in cover.views]
    _, axis = row_axis(np.array([p.position for p in plants]))
    path, ordered, path_cost = _row_path(chosen, start, axis, config.monotone, planner.path)
    seconds["path"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start

    seen = np.zeros(vis.matrix.shape[1], dtype=bool)
    rows = np.array(list(request.visited) + list(cover.views), dtype=np.int64)
    if len(rows):
        seen[vis.matrix[rows].indices] = True
    seeable = vis.seeable
    plant_coverage, plant_voxels = {}, {}
    for i, plant in enumerate(plants):
        mine = owner == i
        plant_voxels[plant.id] = int(mine.sum())
        plant_coverage[plant.id] = float((seen & mine).sum() / max(1, (seeable & mine).sum()))
    return RowPlan(
        views=tuple(ordered), plant_coverage=plant_coverage, plant_voxels=plant_voxels,
        predicted_coverage=cover.covered_fraction, solver_status=cover.status, path_cost=path_cost,
        stage_seconds=seconds, approximations=approximations,
        plant_scale={p.id: s for p, s in zip(plants, scales)}, ignored_points=ignored,
        flags=tuple(flags), cover=cover, path=path,
        replan_after=replan_after(len(ordered), config.planner.replan_fraction),
    )


#: Fraction of the row's time budget kept back for the path stage and the result.
_PATH_RESERVE = 0.05


def _setcover_limit(config: RowConfig, elapsed: float) -> float:
    """The set cover's time limit, seconds, after ``elapsed`` seconds of the plan."""
    limit = config.planner.setcover.time_limit_s
    if config.time_budget_s is None:
        return limit
    left = (1.0 - _PATH_RESERVE) * config.time_budget_s - elapsed
    return min(limit, max(config.min_setcover_s, left))


def nearest_plant(clouds: Sequence[np.ndarray], points: np.ndarray,
                  union: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(index, distance)``, each (K,): the cloud with the nearest point to each of ``points
    (K, 3)`` and that distance. One k-d tree over the clouds' union (``union``: their rows
    stacked in order, when already built), each of its points labelled by its cloud."""
    union = np.vstack(clouds) if union is None else union
    label = np.repeat(np.arange(len(clouds)), [len(c) for c in clouds])
    distance, index = Neighbours(union).query(points)
    return label[index], distance


def _row_path(chosen: list[View], start: View | None, axis: np.ndarray, monotone: bool, cfg: PathConfig):
    """(path result or None, views in path order, Euclidean length from ``start``)."""
    if not chosen:
        return None, [], 0.0
    if monotone:
        s = np.array([v.position @ axis for v in chosen])
        z = np.array([v.position[2] for v in chosen])
        ordered = [chosen[i] for i in np.lexsort((z, s))]
        if start is not None and start.position @ axis > 0.5 * (s.min() + s.max()):
            ordered = ordered[::-1]  # start from the end of the row the robot is nearer to
        points = np.array(([start.position] if start is not None else []) + [v.position for v in ordered])
        return None, ordered, float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    path, ordered = route_through(chosen, start=start, config=cfg.model_copy(update={"metric": "euclidean"}))
    return path, list(ordered), float(path.cost)


def _check_plants(plants: list[RowPlant]) -> None:
    if not plants:
        raise ValueError("plants must hold at least one plant")
    for p in plants:
        if not isinstance(p, RowPlant):
            raise ValueError(f"plants must be RowPlant objects, got {type(p).__name__}")
    duplicate = repeated_ids(p.id for p in plants)
    if duplicate:
        raise ValueError(f"plants: duplicate plant id(s) {', '.join(map(repr, duplicate))}")


def _check_overlap(plants: list[RowPlant], gaps: list[float]) -> None:
    """Refuse two priors with points closer than the smaller of their gaps.

    Only the points of one prior inside the other's bounding box grown by the gap can be that
    close, and the tree search stops at the gap, so far-apart plants cost a box test."""
    low = [p.prior.min(axis=0) for p in plants]
    high = [p.prior.max(axis=0) for p in plants]
    trees: dict[int, Neighbours] = {}
    for i in range(len(plants)):
        for j in range(i + 1, len(plants)):
            gap = min(gaps[i], gaps[j])
            points = plants[j].prior
            near = points[np.all((points >= low[i] - gap) & (points <= high[i] + gap), axis=1)]
            if not len(near):
                continue
            if i not in trees:  # built once, for the first plant whose points come this close
                trees[i] = Neighbours(plants[i].prior)
            tree = trees[i]
            nearest = float(tree.query(near, distance_upper_bound=gap)[0].min())
            if nearest < gap:
                raise ValueError(f"the priors of plants {plants[i].id!r} and {plants[j].id!r} overlap "
                                 f"({nearest:.4f} m apart at the closest); a row's plants must be apart")


def _check_extent(plants: list[RowPlant], view_space: ViewSpace) -> None:
    """Refuse a row wider than its view space: a plant standing past the views along the row."""
    _, axis = row_axis(np.array([p.position for p in plants]))
    along = view_space.positions @ axis
    lo, hi = float(along.min()), float(along.max())
    for p in plants:
        s = float(p.position @ axis)
        if s < lo or s > hi:
            raise ValueError(f"the row is wider than the view space: plant {p.id!r} stands at "
                             f"{s:.3f} m along the row but the views span only {lo:.3f}..{hi:.3f} m; "
                             f"extend the view space along the row")
