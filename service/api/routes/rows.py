"""Crop rows: one plan for every plant of a row segment (neighbours occlude each other)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from fastapi.encoders import jsonable_encoder

from ... import planning
from ...errors import responses
from ...models import PLANT_ID_PATTERN, RowNBVCreate, RowNBVPublic, RowPlanCreate, RowPlanPublic, RowPlansPublic
from ..deps import API_PREFIX, Limit, Offset, IdempotencyKey, PlanningDep, StoreDep, TenantDep
from ..idempotency import body_hash, idempotent

router = APIRouter(prefix=f"{API_PREFIX}/rows", tags=["rows"])

RowPlanIdPath = Annotated[str, Path(pattern=PLANT_ID_PATTERN, max_length=64, description="Id of a row plan (`rowplan_...`).")]


@router.post("/plan", status_code=201, response_model=RowPlanPublic, responses={
    201: {"description": "Planned", "links": {
        "get_row_plan": {"operationId": "rows-get_row_plan", "parameters": {"row_plan_id": "$response.body#/id"}}}},
    **responses(404, 413, 503, 504)})
async def plan_row(body: RowPlanCreate, ctx: PlanningDep, idempotency_key: IdempotencyKey = None):
    """Plan one cycle of a row segment: the fewest views that cover every plant to its target.

    Each plant's prior is its latest stored version; the row observation is split among the
    plants, each prior registered onto its share, and one visibility, set cover and path run over
    the whole row. Nothing is stored when the row is refused.
    """
    async def compute() -> tuple[int, dict[str, Any]]:
        record = await planning.plan_row(ctx, body)
        return 201, jsonable_encoder(RowPlanPublic.model_validate(record.result))

    return await idempotent(ctx, "row_plan", idempotency_key, body_hash(body.model_dump_json()), compute)


@router.post("/nbv", responses=responses(404, 413, 503, 504))
async def row_next_best_view(body: RowNBVCreate, ctx: PlanningDep) -> RowNBVPublic:
    """The row's next-best view before its plan: the candidate that sees the most prior surface
    not yet observed, every plant weighing alike (prior-guided over each plant's latest prior;
    every plant and the observation occlude). Nothing is stored."""
    return await planning.row_next_best_view(ctx, body)


@router.get("/plans", responses=responses())
def list_row_plans(tenant: TenantDep, store: StoreDep, limit: Limit = 50, offset: Offset = 0) -> RowPlansPublic:
    """The tenant's row plans, newest first."""
    plans, count = store.list_row_plans(tenant, limit=limit, offset=offset)
    return RowPlansPublic(data=[RowPlanPublic.model_validate(p.result) for p in plans], count=count)


@router.get("/plans/{row_plan_id}", responses=responses(404))
def get_row_plan(row_plan_id: RowPlanIdPath, tenant: TenantDep, store: StoreDep) -> RowPlanPublic:
    """One row plan."""
    return RowPlanPublic.model_validate(store.get_row_plan(tenant, row_plan_id).result)
