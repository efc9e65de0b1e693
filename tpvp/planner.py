"""The cycle planner: prior + observation -> the ordered views a robot captures (paper Fig. 3).

One cycle of temporal-prior-guided view planning (paper Sec. III):

1. register the previous cycle's model P onto this cycle's observation Q (initial view + one
   next-best view) -> the aligned prior P~ (:mod:`tpvp.registration`);
2. inflate: add the growth candidates I near Q and far from P~ -> P~+ = P~ u Q u I
   (:mod:`tpvp.inflation`);
3. visibility: surface voxels of P~+ at 0.004 m and which candidate view sees which
   (:mod:`tpvp.visibility`);
4. set cover: the fewest views that see every surface voxel the visited views have not
   (:mod:`tpvp.setcover`);
5. global path: the shortest open path from the current view through the chosen views
   (:mod:`tpvp.path`).

:func:`plan_cycle` runs one cycle and returns a :class:`Plan`: :func:`approximate` (steps 1-2,
an :class:`Approximation`) then :func:`plan_on_approximation` (steps 3-5). The first cycle of a plant has no
prior: :func:`first_cycle` captures next-best views by information gain (no prior) until the
gain falls below a threshold or a view budget is spent; the fused scans become the first prior.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Literal, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from tpvp.bounds import MAX_COUNT, MAX_MAGNITUDE, MIN_GRID_M
from tpvp.data.readers import validate_points
from tpvp.inflation import InflationConfig, inflate
from tpvp.path import Leg, PathConfig, PathResult, Route, cost_matrix, route, shortest_path
from tpvp.registration import (RegistrationConfig, RegistrationResult, register, rigid_icp, select_alignment,
                               with_confidence)
from tpvp.registration import get_profile as registration_profile
from tpvp.scale import PlantScale, check_units, resolve_plant_scale
from tpvp.setcover import CoverResult, SetCoverConfig, solve_set_cover
from tpvp.sim.camera import Camera, camera_from, check_reach
from tpvp.viewspace import View, ViewSpace, check_plan_request
from tpvp.viewspace import view_cost_array as _view_costs  # noqa: F401 - the earlier private names (tpvp.rows)
from tpvp.viewspace import view_indices as _ids_to_indices  # noqa: F401
from tpvp.visibility import SurfaceVisibility, VisibilityConfig, compute_visibility

__all__ = [
    "Approximation",
    "FirstCycleConfig",
    "FirstCycleResult",
    "Plan",
    "PlannerConfig",
    "PROFILES",
    "approximate",
    "check_plan_request",
    "ClosedLoopCycle",
    "closed_loop",
    "closed_loop_cycle",
    "first_cycle",
    "config_with_overrides",
    "get_profile",
    "merge_settings",
    "order_views",
    "plan_cycle",
    "plan_on_approximation",
    "replan_after",
    "plant_scale_of",
    "register_and_inflate",
    "restored_registration",
    "register_prior",
    "scaled",
]

STAGES = ("registration", "inflation", "visibility", "setcover", "path", "total")


class FirstCycleConfig(BaseModel):
    """The first cycle of a plant (no prior yet): next-best views by information gain."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant_scale: PlantScale = Field(
        "auto", description="Plant scale s of the first cycle's lengths (voxel_size and margin "
        "are the values at s = 1): a number, or 'auto' = the initial scan's largest distance "
        "from its centroid x 1.25 / 0.12 m, measured once per cycle (tpvp.scale)."
    )
    gain_threshold: float = Field(
        0.001, ge=0, le=MAX_MAGNITUDE, description="Stop when the best view's information gain (unknown voxels "
        "it would reveal) falls below this fraction of the first view's gain. The first NBV's "
        "gain is dominated by the unknown box around the plant, so later gains are tiny in "
        "relative terms: on the bundled tomato 0.02 stopped after 3 views (75-86 % coverage), "
        "0.001 after 4-5 views (87-96 %)."
    )
    max_views: int = Field(
        20, ge=1, le=MAX_COUNT, description="View budget of the first cycle, initial view included."
    )
    voxel_size: float = Field(
        0.004, ge=MIN_GRID_M, le=MAX_MAGNITUDE, description="Occupancy voxel edge of the gain, metres at plant scale 1."
    )
    margin: float = Field(
        0.02, ge=0, le=MAX_MAGNITUDE, description="The occupancy map covers the observation's box grown by this, "
        "metres at plant scale 1."
    )


class PlannerConfig(BaseModel):
    """All settings of one planning cycle, one sub-model per stage (paper defaults)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant_scale: PlantScale = Field(
        "auto", description="Plant scale s: every length of every stage is its value here (the "
        "paper's, for a plant of 0.12 m radius) times s. A number, or 'auto' = the prior's "
        "largest distance from its centroid / 0.12 m (without a prior: the observation's x 1.25)."
    )
    registration: RegistrationConfig = Field(
        default_factory=lambda: registration_profile("default"),
        description="Non-rigid registration (Sec. III-A).",
    )
    registration_mode: Literal["nonrigid", "rigid", "none"] = Field(
        "nonrigid", description="'nonrigid': embedded deformation (the method); 'rigid': ICP "
        "only (the rigid-prior ablation); 'none': the prior as it is."
    )
    registration_choice: bool = Field(
        False, description="With 'nonrigid': keep the warp only where it explains the observation "
        "clearly better than the rigid alignment and the prior as it is (one-sided distance of the "
        "observation to each; tpvp.registration.choose_alignment), else the simpler one; the "
        "registration result's `alignment` says which. Off by default: it never leaves the prior "
        "worse than unregistered, but on the planning benchmark it cost views and time "
        "(docs/registration.md)."
    )
    inflation: InflationConfig = Field(
        default_factory=InflationConfig, description="Growth inflation (Sec. III-B)."
    )
    inflate: bool = Field(
        True, description="Inflate the aligned prior. False is the paper's ablation: only the "
        "aligned prior P~ is kept for the set covering (Table II)."
    )
    visibility: VisibilityConfig = Field(
        default_factory=VisibilityConfig, description="Surface voxels and ray casting (Sec. III-B)."
    )
    setcover: SetCoverConfig = Field(
        default_factory=SetCoverConfig, description="Set covering ILP (Sec. III-B)."
    )
    path: PathConfig = Field(default_factory=PathConfig, description="Global path (Sec. III).")
    first_cycle: FirstCycleConfig = Field(
        default_factory=FirstCycleConfig, description="Strategy for a plant with no prior."
    )
    replan_fraction: float | None = Field(
        None, gt=0, lt=1, description="Closed loop within a cycle: capture this fraction of the "
        "plan's views (rounded up, in path order; the plan's `replan_after`), then plan again from "
        "every scan so far; a plan of at most 2 views is captured whole. None: capture "
        "the whole plan (the paper's single plan per cycle)."
    )

    @model_validator(mode="after")
    def _one_scale(self) -> "PlannerConfig":
        for section in ("registration", "inflation"):
            if getattr(self, section).scale != 1.0:
                raise ValueError(f"config.{section}.scale is set from plant_scale; set plant_scale instead")
        return self


def plant_scale_of(config: PlannerConfig, prior: np.ndarray | None, observation: np.ndarray | None = None,
                   registration: RegistrationResult | None = None) -> float:
    """The plant scale of one cycle as a number: ``config.plant_scale``, or for ``"auto"`` the
    prior's (no prior but a registration: its warped prior's; neither: the observation's, with
    the margin of :func:`tpvp.scale.resolve_plant_scale`)."""
    reference = prior if prior is not None or registration is None else registration.warped
    return resolve_plant_scale(config.plant_scale, reference, observation)


def scaled(config: PlannerConfig, scale: float) -> PlannerConfig:
    """``config`` with the registration's and inflation's lengths multiplied by ``scale`` (their
    ``scale`` fields); the other stages' lengths are multiplied where they are used."""
    return config.model_copy(update={
        "plant_scale": float(scale),
        "registration": config.registration.model_copy(update={"scale": float(scale)}),
        "inflation": config.inflation.model_copy(update={"scale": float(scale)}),
    })


#: Correspondence cut-off of the rigid-ICP ablation, metres at plant scale 1.
RIGID_ICP_MAX_DISTANCE = 0.02

#: ``registration_choice``: a simpler alignment is kept when its mean distance to the observation
#: is at most this many times the best candidate's (measured, docs/registration.md).
ALIGNMENT_FACTOR = 2.0


def register_prior(prior: np.ndarray, observation: np.ndarray, config: PlannerConfig, *,
                   scale: float) -> RegistrationResult:
    """Align ``prior (N, 3)`` to ``observation (M, 3)`` as ``config.registration_mode`` says, with
    every length at plant scale ``scale`` ('none', or an observation of :data:`MIN_OBSERVED_POINTS` or
    more but fewer points than a registration needs: the prior as it is, its Chamfer measured; the
    latter flagged low_confidence)."""
    config = scaled(config, scale)
    return with_confidence(_aligned(prior, observation, config, scale), observation, config.registration)


#: An observation of fewer points than a registration needs but at least this many (a seedling a
#: few pixels wide) keeps the prior as it is; with fewer it is no observation and is refused.
MIN_OBSERVED_POINTS = 3


def _aligned(prior: np.ndarray, observation: np.ndarray, config: PlannerConfig, scale: float) -> RegistrationResult:
    if config.registration_mode == "rigid":
        return rigid_icp(prior, observation, max_distance=RIGID_ICP_MAX_DISTANCE * scale)
    needed = config.registration.checks.min_observation_points
    if config.registration_mode == "none" or MIN_OBSERVED_POINTS <= len(observation) < needed:
        from tpvp.metrics import chamfer_distance

        cd = float(chamfer_distance(prior, observation))
        small = config.registration_mode != "none"
        message = (f"the observation has {len(observation)} points, fewer than the {needed} a registration needs "
                   "(a plant a few pixels wide?): the prior is kept as it is") if small else "registration_mode is none"
        return RegistrationResult(warped=np.asarray(prior, dtype=np.float64), chamfer_before=cd, chamfer_after=cd,
                                  iterations=0, seconds=0.0, converged=True, low_confidence=small,
                                  message=message, profile="none" if not small else config.registration.name,
                                  alignment="none")
    result = register(prior, observation, config=config.registration)
    if not config.registration_choice:
        return result
    rigid = rigid_icp(prior, observation, max_distance=RIGID_ICP_MAX_DISTANCE * scale)
    return select_alignment(result, prior, observation, rigid=rigid.warped,
                            factor=ALIGNMENT_FACTOR)


def _fine_profile() -> PlannerConfig:
    return PlannerConfig(
        visibility=VisibilityConfig(voxel_size=0.002),
        setcover=SetCoverConfig(target_coverage=0.995),
    )


def _closed_loop_profile() -> PlannerConfig:
    return PlannerConfig(
        visibility=VisibilityConfig(voxel_size=0.002),
        setcover=SetCoverConfig(target_coverage=CLOSED_LOOP_TARGET),
        replan_fraction=CLOSED_LOOP_FRACTION,
    )


def _few_views_profile() -> PlannerConfig:
    return PlannerConfig(
        visibility=VisibilityConfig(voxel_size=0.002, grid_shifts=FEW_VIEWS_GRIDS),
        setcover=SetCoverConfig(target_coverage=FEW_VIEWS_TARGET),
    )


#: Profile ``few_views``: ``fine``'s voxels on this many grids shifted by half a voxel, this
#: fraction of all their surface voxels covered (measured, docs/planning.md).
FEW_VIEWS_GRIDS = 4
FEW_VIEWS_TARGET = 0.99


#: Profile ``closed_loop``: half of each plan is captured before planning again, each plan
#: covering this fraction of its approximation (measured, docs/planning.md).
CLOSED_LOOP_FRACTION = 0.5
CLOSED_LOOP_TARGET = 0.99


#: Named planner settings. ``paper``: the paper's values (0.004 m surface voxels, every voxel
#: covered). ``fine``: surface voxels at the simulator's ground-truth resolution (0.002 m) and
#: 99.5 % of the approximation's visible surface covered; measured to reach more ground-truth
#: coverage (over 99 % on both benchmark view spaces) at a moderate cost in views
#: (docs/planning.md). ``closed_loop``: ``fine``'s voxels, 99 % per plan and half of each plan
#: captured before planning again from every scan (``replan_fraction``): fewer views for the
#: same coverage on the benchmark, at more planning calls per cycle. ``few_views``: ``fine``'s
#: voxels on 4 grids shifted by half a voxel, 99 % of them covered: fewer views and a shorter
#: path than ``fine`` for slightly less coverage, at about a second more planning on a
#: 63-view sphere.
PROFILES: dict[str, Callable[[], "PlannerConfig"]] = {
    "paper": PlannerConfig, "fine": _fine_profile, "closed_loop": _closed_loop_profile,
    "few_views": _few_views_profile}

#: The profile the library, the service and its clients plan with when no config is given: the
#: best measured one (docs/planning.md). ``PlannerConfig()`` itself keeps the paper's values.
DEFAULT_PROFILE = "fine"


def default_config() -> PlannerConfig:
    """The settings used when none are given: profile :data:`DEFAULT_PROFILE`."""
    return get_profile(DEFAULT_PROFILE)


def get_profile(name: str) -> PlannerConfig:
    """The named planner profile (a key of :data:`PROFILES`)."""
    try:
        return PROFILES[name]()
    except KeyError:
        raise ValueError(f"name must be one of {sorted(PROFILES)}, got {name!r}") from None


def merge_settings(base: dict, overrides: Mapping, path: str = "config") -> dict:
    """``base`` with ``overrides`` merged in recursively; an unknown key raises ValueError."""
    out = dict(base)
    for key, value in overrides.items():
        if key not in base:
            raise ValueError(f"{path}.{key} is not a known setting")
        if isinstance(value, dict) and isinstance(base[key], dict):
            out[key] = merge_settings(base[key], value, f"{path}.{key}")
        else:
            out[key] = value
    return out


def config_with_overrides(overrides: Mapping | None, *, base: PlannerConfig | None = None) -> PlannerConfig:
    """A :class:`PlannerConfig` from a partial, nested dict of overrides (validated).

    A top-level ``"profile"`` key (a key of :data:`PROFILES`) picks the :func:`get_profile`
    profile the other overrides are merged onto; without it they go onto ``base`` (default
    :func:`default_config`, profile ``fine``). Unknown keys raise :class:`ValueError`; invalid
    values raise pydantic's ``ValidationError`` (a ``ValueError`` too).
    """
    overrides = dict(overrides or {})
    profile = overrides.pop("profile", None)
    if profile is not None and not isinstance(profile, str):
        raise ValueError(f"config.profile must be a profile name, got {profile!r}")
    if profile is not None:
        base = get_profile(profile)
    base = base or default_config()
    if not overrides:
        return base
    return PlannerConfig.model_validate(merge_settings(base.model_dump(), overrides))


@dataclass(frozen=True, eq=False)
class Approximation:
    """Steps 1-2 of a cycle (:func:`approximate`): the aligned, inflated prior P~+.

    Attributes:
        registration: The registration used (None without a prior). In ``registration_mode``
            'none' it is the prior as it is, its Chamfer distance measured.
        points: (K, 3) float64 the approximation P~+ a plan is made on, metres (the observation
            alone without a prior; the aligned prior P~ alone when ``inflate`` is off).
        plant_scale: The plant scale s every length of this cycle is multiplied by.
        seconds: Wall-clock seconds of ``registration``, ``inflation`` and their ``total``.
        flags: "no_prior" or "registration_low_confidence" where they apply.
    """

    registration: RegistrationResult | None
    points: np.ndarray
    plant_scale: float
    seconds: dict[str, float]
    flags: tuple[str, ...] = ()

    def summary(self) -> dict:
        """The registration's figures as plain, JSON-ready data (what a stored registration
        keeps besides its clouds; :func:`restored_registration` reads it back)."""
        reg = self.registration
        if reg is None:
            raise ValueError("an approximation without a prior has no registration to summarise")
        return {"chamfer_before": float(reg.chamfer_before), "chamfer_after": float(reg.chamfer_after),
                "iterations": int(reg.iterations), "converged": bool(reg.converged),
                "low_confidence": bool(reg.low_confidence), "message": str(reg.message or "") or None,
                "profile": reg.profile, "alignment": reg.alignment,
                "confidence": None if reg.confidence is None else float(reg.confidence),
                "thickness": None if reg.thickness is None else float(reg.thickness),
                "seconds": {k: float(v) for k, v in self.seconds.items()}, "plant_scale": float(self.plant_scale)}


def restored_registration(summary: Mapping, warped: np.ndarray) -> RegistrationResult:
    """The registration of an :meth:`Approximation.summary` and its warped prior ``(N, 3)``
    metres, so that a later cycle plans on it without registering again."""
    return RegistrationResult(
        warped=np.asarray(warped, dtype=np.float64), chamfer_before=float(summary["chamfer_before"]),
        chamfer_after=float(summary["chamfer_after"]), iterations=int(summary["iterations"]),
        seconds=float(summary.get("seconds", {}).get("registration", 0.0)), converged=bool(summary["converged"]),
        low_confidence=bool(summary["low_confidence"]), message=summary.get("message") or "",
        profile=summary.get("profile") or "stored", alignment=summary.get("alignment") or "warp",
        confidence=summary.get("confidence"), thickness=summary.get("thickness"))


def approximate(prior: np.ndarray | None, observation: np.ndarray, config: PlannerConfig | None = None, *,
                registration: RegistrationResult | None = None) -> Approximation:
    """Register ``prior (N, 3)`` onto ``observation (M, 3)`` (metres) and inflate: steps 1-2.

    ``prior`` None is a plant's first planned cycle: the observation alone is planned on
    (flagged "no_prior"). ``registration``, one already computed for this prior and observation,
    skips the registration. ``config`` defaults to :func:`default_config`. A prior and an
    observation in different units raise :class:`~tpvp.errors.InputError` ``unit_mismatch``
    (:func:`tpvp.scale.check_units`) before any registration work.
    """
    config = config or default_config()
    observation = validate_points(observation, "observation")
    prior = None if prior is None else validate_points(prior, "prior")
    if prior is not None and registration is None:
        check_units(prior, observation)
    scale = plant_scale_of(config, prior, observation, registration)
    t0 = time.perf_counter()
    # 1. Registration of the prior onto the observation -> P~.
    if registration is None and prior is not None:
        registration = register_prior(prior, observation, config, scale=scale)
    t1 = time.perf_counter()
    # 2. Inflation -> P~+ = P~ u Q u I (the ablation keeps P~ alone).
    if registration is None:
        points = observation
    elif config.inflate:
        points = inflate(registration.warped, observation, config=scaled(config, scale).inflation).approximation
    else:
        points = registration.warped
    t2 = time.perf_counter()
    flags = ("no_prior",) if registration is None else (
        ("registration_low_confidence",) if registration.low_confidence else ())
    return Approximation(registration, np.asarray(points, dtype=np.float64), scale,
                         {"registration": t1 - t0, "inflation": t2 - t1, "total": t2 - t0}, flags)


def register_and_inflate(prior: np.ndarray, observation: np.ndarray,
                         config: PlannerConfig | None = None) -> Approximation:
    """:func:`approximate` of a plant with a prior (the name the earlier releases used)."""
    return approximate(validate_points(prior, "prior"), observation, config)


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
        config: Planner settings; default :func:`default_config` (profile ``fine``;
            ``get_profile("paper")`` gives the paper's settings).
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
    config = config or default_config()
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
    config = config or default_config()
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
    chosen = [view_space[i] for i in cover.views]
    start = [] if request.start is None else [view_space[request.start]]
    path = route(np.array([v.position for v in start + chosen]).reshape(-1, 3), [v.id for v in start + chosen],
                 start=0 if start else None, config=config.path, center=view_space.center, plant_scale=scale)
    ordered = [chosen[i - len(start)] for i in path.nodes if i >= len(start)]
    seconds["path"] = time.perf_counter() - t
    seconds["total"] = approximation.seconds.get("total", 0.0) + time.perf_counter() - t_start

    if cover.status == "trivial":
        flags.append("nothing_to_plan")
    visible = cover.n_voxels - cover.uncoverable
    return Plan(
        views=tuple(ordered),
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


#: Default bound on the plans of one closed-loop cycle; the last one allowed is captured whole.
MAX_CLOSED_LOOP_PLANS = 32


@dataclass(frozen=True, eq=False)
class ClosedLoopCycle:
    """One cycle planned in a closed loop (:func:`closed_loop_cycle`).

    Attributes:
        plans: Every plan made, in order (:class:`Plan`; :func:`closed_loop` with a row
            planner: row plans); the last one was captured whole.
        captured: Ids of the views captured after the visited ones, in capture order.
        observation: (M, 3) the visited views' observation with every captured scan appended.
    """

    plans: tuple[Plan, ...]
    captured: tuple[str, ...]
    observation: np.ndarray


def closed_loop_cycle(prior: np.ndarray | None, observation: np.ndarray, view_space: ViewSpace,
                      capture: Callable[[View], np.ndarray], *, visited: Sequence[str],
                      config: PlannerConfig | None = None, camera: Camera | None = None,
                      max_plans: int = MAX_CLOSED_LOOP_PLANS) -> ClosedLoopCycle:
    """Plan a cycle with :func:`plan_cycle`, capture the first ``replan_after`` views of the plan
    (``capture(view)`` returns the scan's points, metres), plan again from every scan with every
    captured view visited, until a plan is captured whole (no ``replan_after``; every plan of a
    config without ``replan_fraction``). Each plan registers the prior onto the whole observation
    so far and starts its path at the last captured view. ``max_plans`` bounds the loop (the last
    plan allowed is captured whole)."""
    config = config or default_config()

    def plan(observation: np.ndarray, visited: list[str]) -> Plan:
        return plan_cycle(prior, observation, view_space, visited=visited,
                          current_view=visited[-1] if visited else None, config=config, camera=camera)

    return closed_loop(plan, observation, capture, visited=visited, max_plans=max_plans)


def closed_loop(plan: Callable[[np.ndarray, list[str]], Any], observation: np.ndarray,
                capture: Callable[[View], np.ndarray], *, visited: Sequence[str],
                max_plans: int = MAX_CLOSED_LOOP_PLANS) -> ClosedLoopCycle:
    """The loop of :func:`closed_loop_cycle` for any planner: ``plan(observation, visited)``
    returns a plan with ``views`` (in path order) and ``replan_after`` (a :class:`Plan`, or a
    crop row's :class:`~tpvp.rows.RowPlan`); its first ``replan_after`` views are captured, their
    scans appended to the observation and their ids to ``visited``, and ``plan`` is called again
    until a plan is captured whole (the ``max_plans``-th always is)."""
    observation = validate_points(observation, "observation")
    visited = list(visited)
    plans, captured = [], []
    while True:
        made = plan(observation, list(visited))
        plans.append(made)
        last = made.replan_after is None or len(plans) >= max_plans
        take = made.views if last else made.views[:made.replan_after]
        scans = [np.asarray(capture(v), dtype=np.float64).reshape(-1, 3) for v in take]
        observation = np.vstack([observation, *scans])
        visited += [v.id for v in take]
        captured += [v.id for v in take]
        if last or not take:
            return ClosedLoopCycle(tuple(plans), tuple(captured), observation)


#: A plan of at most this many views is captured whole, even with ``replan_fraction``.
REPLAN_WHOLE = 2


def replan_after(n_views: int, fraction: float | None) -> int | None:
    """How many of a plan's ``n_views`` to capture before planning again: ``ceil(fraction x
    n_views)``; None (capture all) without a fraction or for a plan of at most
    :data:`REPLAN_WHOLE` views."""
    if fraction is None or n_views <= REPLAN_WHOLE:
        return None
    return min(n_views, max(1, math.ceil(fraction * n_views - 1e-9)))


def order_views(
    views: Sequence[View],
    *,
    start: View | None = None,
    config: PathConfig | None = None,
    center: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0),
    plant_scale: float = 1.0,
) -> PathResult | None:
    """Shortest open path through ``views`` from ``start`` (node 0 = the current view).

    The sphere metric's detour radius is ``config.sphere_radius`` (scale 1) x ``plant_scale``.

    Node 0 of the returned :class:`~tpvp.path.PathResult` is ``start``; nodes 1..K are
    ``views`` in the given order. Without ``start`` node 0 is a virtual start at zero cost to
    every view, so the path begins wherever it is shortest. Returns None for no views.
    """
    config = config or PathConfig()
    if not views:
        return None
    positions = np.array([v.position for v in views])
    if start is not None:
        positions = np.vstack([start.position, positions])
    c = cost_matrix(positions, metric=config.metric, center=center, radius=config.sphere_radius * plant_scale)
    if start is None:
        c = np.pad(c, ((1, 0), (1, 0)))  # virtual start node 0
    return shortest_path(
        c, start=0, return_to_start=config.return_to_start and start is not None,
        exact_max_nodes=config.exact_max_nodes, time_limit_s=config.time_limit_s,
        deterministic=config.deterministic,
    )


# --------------------------------------------------------------------------------------------
# First cycle (no prior)


@dataclass(frozen=True, eq=False)
class FirstCycleResult:
    """The first cycle of a plant: the views captured by next-best view and the fused scan.

    Attributes:
        views: Captured views in capture order (initial view first).
        gains: Information gain of each view when it was chosen (the initial view: nan).
        observation: (K, 3) fused scans, metres: the prior of the next cycle.
        stop_reason: "gain_threshold", "max_views" or "all_visited".
        seconds: Planner time (NBV choices only, captures excluded).
    """

    views: tuple[View, ...]
    gains: tuple[float, ...]
    observation: np.ndarray
    stop_reason: str
    seconds: float


def first_cycle(
    capture: Callable[[View], np.ndarray],
    view_space: ViewSpace,
    *,
    initial_view: str,
    config: FirstCycleConfig | None = None,
    camera: Camera | None = None,
) -> FirstCycleResult:
    """Reconstruct a plant with no prior by next-best views (information gain).

    Strategy: capture ``initial_view``; then repeatedly choose the unvisited view whose rays
    would reach the most unknown voxels (:func:`tpvp.nbv.information_gain` on the fused scans)
    and capture it, until the best gain drops below ``gain_threshold`` times the first NBV's
    gain, ``max_views`` views are captured, or every view is visited.

    Args:
        capture: Function returning the (K, 3) points (metres) a scan at a view yields.
        view_space: Candidate views.
        initial_view: Id of the first view.
        config: Stopping rule; default :class:`FirstCycleConfig`.
        camera: Camera for the gain (a camera, preset name or mapping); default ``paper``.
    """
    from tpvp import nbv

    config = config or FirstCycleConfig()
    camera = camera_from(camera)
    view = view_space.get(initial_view)
    views, gains, clouds = [view], [math.nan], [validate_points(capture(view), "capture()")]
    reason, first_gain, planner_s = "max_views", None, 0.0
    # one scale for the whole cycle (from the initial scan), so the occupancy grid stays put
    scale = resolve_plant_scale(config.plant_scale, None, clouds[0])
    while len(views) < config.max_views:
        if len(views) == len(view_space):
            reason = "all_visited"
            break
        t = time.perf_counter()
        choice = nbv.information_gain(np.vstack(clouds), view_space, [v.id for v in views], camera=camera,
                                      voxel_size=config.voxel_size, margin=config.margin, plant_scale=scale)
        planner_s += time.perf_counter() - t
        first_gain = choice.gain if first_gain is None else first_gain
        if choice.gain <= config.gain_threshold * max(first_gain, 1e-12) or choice.gain <= 0:
            reason = "gain_threshold"
            break
        view = view_space.get(choice.view_id)
        views.append(view)
        gains.append(float(choice.gain))
        clouds.append(validate_points(capture(view), "capture()"))
    return FirstCycleResult(tuple(views), tuple(gains), np.vstack(clouds), reason, planner_s)


# --------------------------------------------------------------------------------------------
# Stages


#: A view space whose views (visited or allowed) see less than this fraction of the plant's
#: surface voxels cannot see the plant: the plan is refused rather than made on a sliver.
MIN_VISIBLE_FRACTION = 0.01


def check_sees_plant(vis: SurfaceVisibility, view_space: ViewSpace, visited: Sequence[int],
                     forbidden: Sequence[int], points: np.ndarray) -> None:
    """Refuse (:class:`~tpvp.errors.InputError` ``invalid_input``) a view space whose visited and
    allowed views see less than :data:`MIN_VISIBLE_FRACTION` of the surface voxels (``points``
    (K, 3) metres, the approximation): no plan could see the plant. The message gives the share
    that is visible, what forbidden views would add and how far the view space's centre is from
    the plant's centroid (a preset centred elsewhere is the usual cause)."""
    from tpvp.errors import InputError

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


def _path_order(path: PathResult, has_start: bool) -> list[int]:
    """Indices into the chosen views from a path over [start] + chosen (start dropped)."""
    return [i - 1 for i in path.order[1:] if i != 0]
