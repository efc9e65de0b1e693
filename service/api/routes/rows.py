"""Crop rows: one plan for every plant of a row segment (neighbours occlude each other)."""

from __future__ import annotations

import functools
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from fastapi.encoders import jsonable_encoder
from starlette.concurrency import run_in_threadpool

from tpvp.row_inputs import plant_position, row_space
from tpvp.viewspace import repeated_ids

from ... import tasks
from ...core.config import Settings
from ...errors import APIError, responses
from ...models import MAX_INT, PLANT_ID_PATTERN, RowPlanCreate, RowPlanPublic, RowPlansPublic, library_camera
from ...storage import Store
from ..clouds import parse_inline
from ..deps import API_PREFIX, IdempotencyKey, MetricsDep, PoolDep, SettingsDep, StoreDep, TenantDep
from ..idempotency import body_hash, idempotent
from ..viewspaces import build_view_space

router = APIRouter(prefix=f"{API_PREFIX}/rows", tags=["rows"])

RowPlanIdPath = Annotated[str, Path(pattern=PLANT_ID_PATTERN, max_length=64, description="Id of a row plan (`rowplan_...`).")]
Limit = Annotated[int, Query(ge=1, le=200, description="Page size.")]
Offset = Annotated[int, Query(ge=0, le=MAX_INT, description="Items to skip.")]


def check_row(body: RowPlanCreate, settings: Settings) -> None:
    """422 ``invalid_plants`` for a repeated plant id, ``too_many_plants`` above the limit."""
    ids = [p.id for p in body.plants]
    repeated = repeated_ids(ids)
    if repeated:
        raise APIError(422, "invalid_plants", f"plants: repeated plant id(s) {', '.join(map(repr, repeated[:5]))}; "
                       "each plant of a row appears once")
    if len(ids) > settings.max_row_plants:
        raise APIError(422, "too_many_plants", f"{len(ids)} plants exceed the limit of {settings.max_row_plants} "
                       "of one row plan (TPVP_MAX_ROW_PLANTS); plan the row in shorter segments")


def load_row(store: Store, tenant: str, body: RowPlanCreate) -> list[tuple[str, int, Any, Any]]:
    """``(id, prior version, prior (N, 3), position (3,))`` per plant: its latest prior (404
    ``plant_not_found`` naming a plant that is unknown or another tenant's)."""
    out = []
    for plant in body.plants:
        record, prior = store.load_prior(tenant, plant.id, None)
        position = plant_position(prior) if plant.position is None else plant.position
        out.append((plant.id, record.version, prior, position))
    return out


@router.post("/plan", status_code=201, response_model=RowPlanPublic, responses={
    201: {"description": "Planned", "links": {
        "get_row_plan": {"operationId": "rows-get_row_plan", "parameters": {"row_plan_id": "$response.body#/id"}}}},
    **responses(404, 413, 503, 504)})
async def plan_row(body: RowPlanCreate, tenant: TenantDep, store: StoreDep, settings: SettingsDep, pool: PoolDep,
                   metrics: MetricsDep, idempotency_key: IdempotencyKey = None):
    """Plan one cycle of a row segment: the fewest views that cover every plant to its target.

    Each plant's prior is its latest stored version; the row observation is split among the
    plants, each prior registered onto its share, and one visibility, set cover and path run over
    the whole row. Nothing is stored when the row is refused.
    """
    digest = body_hash(body.model_dump_json())

    async def compute() -> tuple[int, dict[str, Any]]:
        check_row(body, settings)
        space = forbidden = costs = None
        if body.view_space is not None:
            space, forbidden, costs = build_view_space(body.view_space, settings)
        elif body.row_view_space.n > settings.max_views:
            raise APIError(422, "too_many_views", f"{body.row_view_space.n} views exceed the limit of {settings.max_views}")
        camera = library_camera(body.camera)
        overrides = dict(body.config or {})
        tasks.check_bounds(overrides, max_seconds=settings.request_timeout_s)
        observation = parse_inline(body.observation, settings, name="observation")
        plants = await run_in_threadpool(load_row, store, tenant, body)
        for _, _, prior, _ in plants:  # the registration bound holds for each plant
            tasks.check_work(overrides or None, prior_points=len(prior), observation_points=len(observation))
        if space is None:
            space = await run_in_threadpool(row_space, body.row_view_space.model_dump(),
                                            [p[3] for p in plants], [p[2] for p in plants])
            forbidden, costs = [], None
        row: dict[str, Any] = {"monotone": body.monotone}
        for name in ("split_distance", "overlap_distance"):
            if getattr(body, name) is not None:
                row[name] = getattr(body, name)
        job = functools.partial(
            tasks.row_plan_task, [(i, prior, position) for i, _, prior, position in plants], observation, space,
            visited=body.visited, current_view=body.current_view, forbidden=[*forbidden, *body.forbidden],
            view_costs=costs, overrides=overrides or None, row=row, camera=camera)
        out = await pool.run(job, timeout_s=settings.request_timeout_s)
        metrics.observe_stages({k: v for k, v in out["stage_seconds"].items() if k != "total"})
        metrics.solver_status.labels(status=out["solver_status"]).inc()
        versions = {i: version for i, version, _, _ in plants}
        out["plants"] = [{**p, "prior_version": versions[p["plant_id"]]} for p in out["plants"]]
        rec = await run_in_threadpool(store.add_row_plan, tenant, out, keep=settings.keep_row_plans)
        return 201, jsonable_encoder(RowPlanPublic.model_validate(rec.result))

    return await idempotent(store, settings, tenant, "row_plan", idempotency_key, digest, compute)


@router.get("/plans", responses=responses())
def list_row_plans(tenant: TenantDep, store: StoreDep, limit: Limit = 50, offset: Offset = 0) -> RowPlansPublic:
    """The tenant's row plans, newest first."""
    plans, count = store.list_row_plans(tenant, limit=limit, offset=offset)
    return RowPlansPublic(data=[RowPlanPublic.model_validate(p.result) for p in plans], count=count)


@router.get("/plans/{row_plan_id}", responses=responses(404))
def get_row_plan(row_plan_id: RowPlanIdPath, tenant: TenantDep, store: StoreDep) -> RowPlanPublic:
    """One row plan."""
    return RowPlanPublic.model_validate(store.get_row_plan(tenant, row_plan_id).result)
