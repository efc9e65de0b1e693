"""Steps 3-5 of a cycle on an approximation, and the whole cycle.

:func:`plan_on_approximation`: visibility of the approximation's surface voxels from every
candidate view (:mod:`tpvp.visibility`), the set cover (:mod:`tpvp.setcover`), the path through
the chosen views (:func:`tpvp.path.route`). :func:`plan_cycle` is
:func:`~tpvp.cycle.approximation.approximate` then :func:`plan_on_approximation`; both return a
:class:`Plan`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from tpvp.errors import InputError
from tpvp.path import Leg, Route, route_through
from tpvp.registration import RegistrationResult
from tpvp.setcover import CoverResult, SetCoverConfig, solve_set_cover
from tpvp.sim.camera import Camera, camera_from, check_reach
from tpvp.viewspace import View, ViewSpace, check_plan_request
from tpvp.visibility import SurfaceVisibility, VisibilityConfig, compute_visibility

from .approximation import Approximation, approximate
from .config import PlannerConfig

__all__ = ["MIN_VISIBLE_FRACTION", "Plan", "REPLAN_WHOLE", "STAGES", "check_sees_plant", "plan_cycle",
           "plan_on_approximation", "replan_after"]

#: The stages of :attr:`Plan.stage_seconds`.
STAGES = ("registration", "inflation", "visibility", "setcover", "path", "total")

#: A view space whose views (visited or allowed) see less than this fraction of the plant's
#: surface voxels cannot see the plant: the plan is refused rather than made on a sliver.
MIN_VISIBLE_FRACTION = 0.01

#: A plan of at most this many views is captured whole, even with ``replan_fraction``.
REPLAN_WHOLE = 2


@dataclass(frozen=True, eq=False)
class Plan:
    """The outcome of one planning cycle.

    Attributes:
        views: The views to capture, in path order, not including the visited ones.
        predicted_coverage: Fraction of the *visible* surface voxels (those some visited or
            allowed view sees) that the visited and planned views see together: exactly
            ``1 - uncovered_voxels / (surface_voxels - unseeable_voxels)`` (1.0 for a full cover).
        uncovered_voxels: Visible surface voxels that the visited and planned views leave unseen
            (what a coverage target below 1 leaves out); 0 for a full cover and for
            ``nothing_to_plan``.
        surface_voxels: Every surface voxel of the approximation.
        unseeable_voxels: Surface voxels no visited or allowed view sees (occluded, out of the
            views' frusta, or seen only by forbidden views): counted in no coverage figure.
            With ``visibility.grid_shifts`` the three counts are of every grid (about
            ``grid_shifts`` times the one-grid counts).
        solver_status: Set cover status ("optimal", "feasible", "greedy", "trivial").
        objective: Set cover objective (the number of new views under unit costs).
        bound: The solver's bound on the objective.
        path_cost: Movement cost of the path from the current view through ``views`` (and back
            to it with ``path.return_to_start``), metres: the sum of ``path.legs``.
        path_metric: "euclidean" or "sphere".
        stage_seconds: Wall-clock seconds per stage: registration, inflation, visibility,
            setcover, path and total.
        registration: The registration used (None without a prior).
        approximation: (K, 3) the approximation P~+ planned on, metres.
        flags: Warnings, e.g. "solver_timeout", "registration_low_confidence", "no_prior".
        cover: The full set cover result.
        path: The path by view id over the current view (when there is one), then ``views``;
            its legs (source id, target id, cost) include the return leg of a closed tour.
        plant_scale: The plant scale s every length of this cycle was multiplied by.
        replan_after: With ``config.replan_fraction``: how many of ``views`` (the first, in path
            order) to capture before planning again from every scan; None: capture them all.
    """

    views: tuple[View, ...]
    predicted_coverage: float
    uncovered_voxels: int
    solver_status: str
    objective: float
    bound: float
    path_cost: float
    path_metric: str
    stage_seconds: dict[str, float]
    registration: RegistrationResult | None
    approximation: np.ndarray
    flags: tuple[str, ...]
    cover: CoverResult | None = None
    path: Route | None = None
    plant_scale: float = 1.0
    replan_after: int | None = None
    surface_voxels: int = 0
    unseeable_voxels: int = 0

    @property
    def view_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.views)

    @property
    def legs(self) -> tuple[Leg, ...]:
        """The path's moves (source id, target id, cost), the return leg included."""
        return () if self.path is None else self.path.legs

    def summary(self, *, path: bool = True) -> dict:
        """Plain, JSON-ready data: the views (``id``, ``position``, ``orientation``), coverage,
        solver figures (a non-finite objective or bound as None), timings, flags, plant scale and
        (with ``path``, else None) the path's :meth:`~tpvp.path.Route.summary`."""
        return {
            "views": [v.summary() for v in self.views],
            "predicted_coverage": float(self.predicted_coverage), "uncovered_voxels": int(self.uncovered_voxels),
            "surface_voxels": int(self.surface_voxels), "unseeable_voxels": int(self.unseeable_voxels),
            "solver_status": str(self.solver_status), "objective": _finite(self.objective),
            "bound": _finite(self.bound), "stage_seconds": {k: float(v) for k, v in self.stage_seconds.items()},
            "flags": list(self.flags), "plant_scale": float(self.plant_scale),
            "path": self.path.summary() if path and self.path is not None else None,
            "replan_after": self.replan_after,
        }


def _finite(value) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def plan_cycle(
    prior: np.ndarray | None,
    observation: np.ndarray,
    view_space: ViewSpace,
    *,
    visited: Sequence[str] = (),
    current_view: str | None = None,
    forbidden: Sequence[str] = (),
    view_costs: Mapping[str, float] | None = None,
    config: PlannerConfig | None = None,
    registration: RegistrationResult | None = None,
    camera: Camera | None = None,
) -> Plan:
    """Plan the views of one cycle (paper Fig. 3): :func:`approximate`, then
    :func:`plan_on_approximation`.

    Args:
        prior: (N, 3) the previous cycle's model of the plant, same world frame, metres; None on
            a plant's first cycle (then the observation alone is planned on, flagged "no_prior").
        observation: (M, 3) this cycle's fused scans (initial view + next-best view), metres.
        view_space: Candidate views.
        visited: Ids of the views already captured this cycle (their voxels count as covered;
            they are never planned again).
        current_view: Id of the robot's current view, the path's fixed start; default the last
            visited view; with neither the path starts at whichever planned view is best.
        forbidden: Ids of unreachable views.
        view_costs: Optional per-view costs (id -> cost > 0; missing ids cost 1).
        config: Planner settings; default ``PlannerConfig()`` (``get_profile("paper")`` gives
            the paper's settings).
        registration: A registration already computed for this prior and observation; the
            registration stage is then skipped.
        camera: Camera of the visibility stage: a :class:`~tpvp.sim.camera.Camera`, a preset
            name or a mapping of its fields; default the simulator's (``paper``).

    Returns:
        A :class:`Plan`.

    Raises:
        ValueError: On malformed clouds, ids not in the view space, bad costs, a bad camera, a
            view inside the plant, or a view space from which the camera cannot see the plant.
        RegistrationError: When the prior and the observation cannot be registered.
        PlanningError: When every view not visited is forbidden while surface remains unseen.
    """
    config = config or PlannerConfig()
    camera = camera_from(camera)
    check_plan_request(view_space, visited=visited, current_view=current_view, forbidden=forbidden,
                       view_costs=view_costs)  # bad ids fail before the registration's work
    # 1-2. Register the prior onto the observation and inflate -> P~+.
    approximation = approximate(prior, observation, config, registration=registration)
    # 3-5. Visibility, set cover, path.
    return plan_on_approximation(approximation, view_space, visited=visited, current_view=current_view,
                                 forbidden=forbidden, view_costs=view_costs, config=config, camera=camera)


def plan_on_approximation(
    approximation: Approximation,
    view_space: ViewSpace,
    *,
    visited: Sequence[str] = (),
    current_view: str | None = None,
    forbidden: Sequence[str] = (),
    view_costs: Mapping[str, float] | None = None,
    config: PlannerConfig | None = None,
    camera: Camera | None = None,
) -> Plan:
    """Steps 3-5 of a cycle on an :func:`approximate` result: visibility, set cover, path.

    The arguments after ``view_space`` are those of :func:`plan_cycle`; every length is taken at
    ``approximation.plant_scale``. Raises as :func:`plan_cycle` does (but for the registration).
    """
    config = config or PlannerConfig()
    camera = camera_from(camera)
    request = check_plan_request(view_space, visited=visited, current_view=current_view, forbidden=forbidden,
                                 view_costs=view_costs)
    scale, points = approximation.plant_scale, approximation.points
    seconds = {**dict.fromkeys(STAGES, 0.0), **approximation.seconds}
    flags = list(approximation.flags)
    t_start = time.perf_counter()

    # 3. Visibility of the surface voxels from every candidate view.
    t = time.perf_counter()
    check_reach(camera, view_space.positions, points)
    vis = _visibility(points, view_space, config.visibility, camera, scale)
    check_sees_plant(vis, view_space, request.visited, request.forbidden, points)
    seconds["visibility"] = time.perf_counter() - t

    # 4. Set cover: the fewest views seeing what the visited views have not.
    t = time.perf_counter()
    cover = _cover(vis, request.visited, request.forbidden, request.costs, config.setcover)
    if cover.timed_out:
        flags.append("solver_timeout")
    seconds["setcover"] = time.perf_counter() - t

    # 5. Global path from the current view through the chosen views.
    t = time.perf_counter()
    start = None if request.start is None else view_space[request.start]
    path, ordered = route_through([view_space[i] for i in cover.views], start=start, config=config.path,
                                  center=view_space.center, plant_scale=scale)
    seconds["path"] = time.perf_counter() - t
    seconds["total"] = approximation.seconds.get("total", 0.0) + time.perf_counter() - t_start

    if cover.status == "trivial":
        flags.append("nothing_to_plan")
    visible = cover.n_voxels - cover.uncoverable
    return Plan(
        views=ordered,
        predicted_coverage=cover.covered_fraction,
        uncovered_voxels=visible - round(cover.covered_fraction * visible),
        surface_voxels=cover.n_voxels,
        unseeable_voxels=cover.uncoverable,
        solver_status=cover.status,
        objective=cover.objective,
        bound=cover.bound,
        path_cost=path.cost,
        path_metric=config.path.metric,
        stage_seconds=seconds,
        registration=approximation.registration,
        approximation=points,
        flags=tuple(flags),
        cover=cover,
        path=path,
        plant_scale=scale,
        replan_after=replan_after(len(ordered), config.replan_fraction),
    )


def replan_after(n_views: int, fraction: float | None) -> int | None:
    """How many of a plan's ``n_views`` to capture before planning again: ``ceil(fraction x
    n_views)``; None (capture all) without a fraction or for a plan of at most
    :data:`REPLAN_WHOLE` views."""
    if fraction is None or n_views <= REPLAN_WHOLE:
        return None
    return min(n_views, max(1, math.ceil(fraction * n_views - 1e-9)))


def check_sees_plant(vis: SurfaceVisibility, view_space: ViewSpace, visited: Sequence[int],
                     forbidden: Sequence[int], points: np.ndarray) -> None:
    """Refuse (:class:`~tpvp.errors.InputError` ``invalid_input``) a view space whose visited and
    allowed views see less than :data:`MIN_VISIBLE_FRACTION` of the surface voxels (``points``
    (K, 3) metres, the approximation): no plan could see the plant. The message gives the share
    that is visible, what forbidden views would add and how far the view space's centre is from
    the plant's centroid (a preset centred elsewhere is the usual cause)."""
    n_surface = vis.matrix.shape[1]
    usable = np.ones(len(view_space), dtype=bool)
    usable[list(forbidden)] = False
    usable[list(visited)] = True
    if n_surface == 0 or not usable.any():  # every view forbidden: the set cover's PlanningError
        return
    visible = _seen_by(vis.matrix, usable)
    if visible >= MIN_VISIBLE_FRACTION * n_surface:
        return
    by_forbidden = _seen_by(vis.matrix, ~usable)
    offset = float(np.linalg.norm(np.asarray(view_space.center) - points.mean(axis=0)))
    share = visible / n_surface
    why = (f"no view sees any of the plant's {n_surface} surface voxels" if visible == 0
           else f"its views see {visible} of the plant's {n_surface} surface voxels ({share:.1%}; at least "
                f"{MIN_VISIBLE_FRACTION:.0%} needed)")
    hint = (f"; the forbidden views would see {by_forbidden}" if by_forbidden else "")
    raise InputError(
        f"the view space cannot see the plant: {why}{hint}; the view space's centre is {offset:.3f} m from the "
        f"plant's centroid (centre the view space on the plant, or give views that look at it)", "invalid_input",
        {"surface_voxels": n_surface, "visible_voxels": visible, "visible_fraction": share,
         "forbidden_visible_voxels": by_forbidden, "center_distance": offset})


def _seen_by(matrix, views: np.ndarray) -> int:
    """Surface voxels (columns of the (V, S) visibility ``matrix``) that at least one of the views
    in the (V,) mask ``views`` sees."""
    if not views.any():
        return 0
    return int((np.asarray(matrix[np.flatnonzero(views)].sum(axis=0)).ravel() > 0).sum())


def _visibility(points, view_space, cfg: VisibilityConfig, camera, scale: float) -> SurfaceVisibility:
    return compute_visibility(
        points, view_space, voxel_size=cfg.voxel_size * scale, camera=camera, table=cfg.table,
        table_size=cfg.table_size * scale, table_z=cfg.table_z,
        min_view_clearance=cfg.min_view_clearance * scale,
        grid_shifts=cfg.grid_shifts if len(view_space) <= cfg.grid_shifts_max_views else 1,
    )


def _cover(vis: SurfaceVisibility, visited, forbidden, costs, cfg: SetCoverConfig) -> CoverResult:
    return solve_set_cover(
        vis.matrix, visited=visited, forbidden=forbidden, costs=costs,
        target_coverage=cfg.target_coverage, max_views=cfg.max_views,
        time_limit_s=cfg.time_limit_s, **cfg.solver_options(),
    )
