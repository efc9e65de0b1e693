"""Plan one cycle of a plant: from a stored registration, or registering an observation first."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from tpvp.bounds import check_registration_work

from .backend import Backend
from .candidates import Candidates
from .config import with_path_metric
from .registrations import store_registration
from .storage import Record

if TYPE_CHECKING:  # the planner (torch) loads on first use
    from tpvp.cycle import Approximation, Plan, PlannerConfig
    from tpvp.registration import RegistrationResult
    from tpvp.viewspace import ViewSpace

__all__ = ["PlanRequest", "Planned", "approximate_and_plan", "plan"]


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """One cycle of ``plant_id`` over ``candidates``: from exactly one of ``registration_id``
    (a stored registration), ``observation`` (N, 3) metres or ``scan_id`` (a scan's fused frames),
    both of which register prior ``prior_version`` (None: the latest) first; ``visited``,
    ``current_view`` and ``forbidden`` view ids, the planner ``config`` overrides, the path's
    ``path_metric`` (None: the config's), whether the stored plan keeps its path
    (``include_path``) and the ``camera`` (a preset name, camera fields or a Camera; None: the
    default)."""

    plant_id: str
    candidates: Candidates
    visited: Sequence[str] = ()
    current_view: str | None = None
    forbidden: Sequence[str] = ()
    registration_id: str | None = None
    observation: np.ndarray | None = None
    scan_id: str | None = None
    prior_version: int | None = None
    config: Mapping[str, Any] | None = None
    path_metric: str | None = None
    include_path: bool = False
    camera: Any = None
    arm: Any = None  # a tpvp.arm.plan.ArmRequest (or its fields): plan for that robot


@dataclass(frozen=True, eq=False)
class Planned:
    """The stored plan (the storage's record), the library's plan and approximation."""

    record: Record
    plan: Plan
    approximation: Approximation


async def plan(backend: Backend, request: PlanRequest) -> Planned:
    """Check the request (camera, config, view ids) before any registration work; take the
    stored registration or register the observation; plan; store the new registration and the
    plan with what its 3D page draws."""
    from tpvp.arm.plan import arm_request
    from tpvp.cycle import restored_registration
    from tpvp.sim.camera import camera_from
    from tpvp.viewer import plan_scene
    from tpvp.viewspace import check_plan_request

    camera = camera_from(request.camera)
    config = backend.config(with_path_metric(request.config, request.path_metric))
    arm = arm_request(request.arm)  # a wrong robot is invalid_robot, before any work
    space = request.candidates.space
    cycle = {"visited": list(request.visited), "current_view": request.current_view,
             "forbidden": request.candidates.forbidden(request.forbidden), "view_costs": request.candidates.costs}
    check_plan_request(space, **cycle)
    prior = registration = scale = None
    if request.registration_id is not None:
        stored = await backend.storage.load_registration(request.plant_id, request.registration_id)
        observation, prior_version = stored.observation, stored.prior_version  # the warp replaces the prior
        registration, scale = restored_registration(stored.summary, stored.warped), stored.summary.get("plant_scale")
    else:
        loaded = await backend.storage.load_prior(request.plant_id, request.prior_version)
        observation = await backend.observation(request.plant_id, request.observation, request.scan_id)
        check_registration_work(config, prior_points=len(loaded.points), observation_points=len(observation))
        prior, prior_version = loaded.points, loaded.version
    approximation, result, arm_answer = await backend.compute(
        approximate_and_plan, prior, observation, space, **cycle, config=config, registration=registration,
        registration_scale=scale, camera=camera, arm=arm)
    registration_id = request.registration_id
    if registration is None and approximation.registration is not None:
        registration_id = (await store_registration(backend, request.plant_id, prior_version, approximation,
                                                    observation, scan_id=request.scan_id)).id
    summary = {**result.summary(path=request.include_path), "prior_version": prior_version,
               "registration_id": registration_id, "arm": arm_answer}
    scene = plan_scene(space, visited=list(request.visited), current_view=request.current_view,
                       path_metric=config.path.metric, sphere_radius=config.path.sphere_radius)
    return Planned(await backend.storage.add_plan(request.plant_id, summary, scene), result, approximation)


def approximate_and_plan(prior: np.ndarray | None, observation: np.ndarray, view_space: ViewSpace, *,
                         visited: list[str], current_view: str | None, forbidden: list[str],
                         view_costs: Mapping[str, float] | None, config: PlannerConfig,
                         registration: RegistrationResult | None = None, registration_scale: float | None = None,
                         camera: Any = None, arm: Any = None) -> tuple[Approximation, Plan, dict | None]:
    """One cycle's computation: ``(approximation, plan, arm answer)``, :func:`tpvp.cycle.approximate`
    (skipping the registration when ``registration`` is given) then
    :func:`~tpvp.cycle.plan_on_approximation`.

    A stored ``registration`` comes without its prior: an 'auto' plant scale is then the one it
    was made at (``registration_scale``), not one measured anew on the warped prior.

    With ``arm`` (a :class:`tpvp.arm.plan.ArmRequest`) the views the arm cannot reach are
    forbidden (the approximation is the obstacle it keeps clear of), the plan's views are put in
    the arm's joint-space route order (its Euclidean path dropped) and the third element is
    :func:`tpvp.arm.plan.arm_answer`; without, it is None."""
    from tpvp.cycle import approximate, plan_on_approximation

    if registration is not None and registration_scale and config.plant_scale == "auto":
        config = config.model_copy(update={"plant_scale": float(registration_scale)})
    approximation = approximate(prior, observation, config, registration=registration)
    if arm is not None:
        from tpvp.arm.plan import request_reach

        robot, checker, reach = request_reach(arm, view_space, np.vstack([approximation.points, observation]))
        forbidden = sorted(set(forbidden) | (set(reach.unreachable) - set(visited)))
    result = plan_on_approximation(approximation, view_space, visited=visited, current_view=current_view,
                                   forbidden=forbidden, view_costs=view_costs, config=config, camera=camera)
    if arm is None:
        return approximation, result, None
    from dataclasses import replace

    from tpvp.arm.plan import arm_answer, request_start, route_on_arm

    start = request_start(arm, reach, current_view or (visited[-1] if visited else None))
    route = route_on_arm(robot, checker, reach, result.view_ids, start=start, config=arm.options)
    ordered = tuple(view_space.get(i) for i in route.view_ids)
    planned = replace(result, views=ordered, path=None, path_cost=route.path_length)
    return approximation, planned, arm_answer(route, reach)
