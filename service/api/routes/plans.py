"""Plans (one planning cycle: set cover over the approximation, path) and the next best view."""

from __future__ import annotations

import functools
from typing import Any

from fastapi import APIRouter
from fastapi.encoders import jsonable_encoder
from starlette.concurrency import run_in_threadpool

from ... import tasks
from ...errors import APIError, responses
from ...models import NBVCreate, NBVPublic, PlanCreate, PlanPublic, PlansPublic, library_camera
from ...storage import NotFound
from ..clouds import parse_inline
from ..deps import API_PREFIX, IdempotencyKey, RecordIdPath, MetricsDep, PlantIdPath, PoolDep, SettingsDep, StoreDep, TenantDep
from ..idempotency import body_hash, idempotent
from ..viewspaces import build_view_space
from .registrations import store_registration

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["plans"])


@router.post("/{plant_id}/plan", status_code=201, response_model=PlanPublic, responses={
    201: {"description": "Planned", "links": {
        "path": {"operationId": "path-plan_path", "requestBody": {"views": "$response.body#/views"}},
        "get_plan": {"operationId": "plans-get_plan", "parameters": {
            "plant_id": "$response.body#/plant_id", "plan_id": "$response.body#/id"}}}},
    **responses(404, 413, 503, 504)})
async def plan(plant_id: PlantIdPath, body: PlanCreate, tenant: TenantDep, store: StoreDep, settings: SettingsDep,
               pool: PoolDep, metrics: MetricsDep, idempotency_key: IdempotencyKey = None):
    """Plan one cycle: the fewest views that cover the approximation, with poses and coverage.

    Plans from a stored registration (``registration_id``) or registers an inline ``observation``
    first (that registration is stored and its id returned). ``include_path`` adds the order.
    """
    digest = body_hash(body.model_dump_json())

    async def compute() -> tuple[int, dict[str, Any]]:
        space, forbidden, costs = build_view_space(body.view_space, settings)
        camera = library_camera(body.camera)
        overrides = dict(body.config or {})
        if body.path_metric is not None:
            overrides["path"] = {**overrides.get("path", {}), "metric": body.path_metric}
        tasks.check_bounds(overrides, max_seconds=settings.request_timeout_s)
        registration = warped = None
        if body.registration_id is not None:
            reg, arrays = await run_in_threadpool(store.load_registration, tenant, plant_id, body.registration_id)
            observation, warped, registration = arrays["observation"], arrays["warped"], reg.result
            prior_version = reg.prior_version
            prior = None  # the stored registration's warp replaces the prior
        else:
            observation = parse_inline(body.observation, settings, name="observation")
            record, prior = await run_in_threadpool(store.load_prior, tenant, plant_id, body.prior_version)
            tasks.check_work(overrides or None, prior_points=len(prior), observation_points=len(observation))
            prior_version = record.version
        job = functools.partial(
            tasks.plan_task, prior, observation, space, visited=body.visited, current_view=body.current_view,
            forbidden=[*forbidden, *body.forbidden], view_costs=costs, overrides=overrides or None,
            registration=registration, warped=warped, include_path=body.include_path, camera=camera)
        out = await pool.run(job, timeout_s=settings.request_timeout_s)
        metrics.observe_stages({k: v for k, v in out["stage_seconds"].items() if k != "total"})
        metrics.solver_status.labels(status=out["solver_status"]).inc()
        registration_id = body.registration_id
        new = out.pop("new_registration", None)
        if new is not None:
            registration_id = (await store_registration(store, tenant, plant_id, prior_version, new, observation)).id
        result = {**out, "prior_version": prior_version, "registration_id": registration_id}
        rec = await run_in_threadpool(store.add_plan, tenant, plant_id, result)
        return 201, jsonable_encoder(PlanPublic.model_validate(rec.result))

    return await idempotent(store, settings, tenant, f"plan:{plant_id}", idempotency_key, digest, compute)


@router.get("/{plant_id}/plans", responses=responses(404))
def list_plans(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep) -> PlansPublic:
    """The plant's latest plans, newest first."""
    plans = store.list_plans(tenant, plant_id)
    return PlansPublic(data=[PlanPublic.model_validate(p.result) for p in plans], count=len(plans))


@router.get("/{plant_id}/plans/{plan_id}", responses=responses(404))
def get_plan(plant_id: PlantIdPath, plan_id: RecordIdPath, tenant: TenantDep, store: StoreDep) -> PlanPublic:
    """One plan."""
    return PlanPublic.model_validate(store.get_plan(tenant, plant_id, plan_id).result)


@router.post("/{plant_id}/nbv", responses=responses(404, 413, 503, 504))
async def next_best_view(plant_id: PlantIdPath, body: NBVCreate, tenant: TenantDep, store: StoreDep,
                         settings: SettingsDep, pool: PoolDep) -> NBVPublic:
    """The next best view: ``prior_guided`` (needs the plant's prior) or ``information_gain``
    (no prior; for a plant's first cycle, the plant need not exist yet)."""
    space, _, _ = build_view_space(body.view_space, settings)
    observation = parse_inline(body.observation, settings, name="observation")
    prior = None
    if body.method == "prior_guided":
        try:
            _, prior = await run_in_threadpool(store.load_prior, tenant, plant_id, None)
        except NotFound:
            raise APIError(404, "plant_not_found", f"plant {plant_id!r} not found (prior_guided needs its prior; "
                           "use method information_gain on a first cycle)") from None
    out = await pool.run(tasks.nbv_task, prior, observation, space, body.visited, body.method,
                         library_camera(body.camera), body.plant_scale, timeout_s=settings.request_timeout_s)
    return NBVPublic(plant_id=plant_id, **out)
