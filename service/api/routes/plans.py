"""Plans (one planning cycle: set cover over the approximation, path) and the next best view."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.encoders import jsonable_encoder

from ... import planning
from ...errors import responses
from ...models import NBVCreate, NBVPublic, PlanCreate, PlanPublic, PlansPublic
from ..deps import API_PREFIX, Limit, Offset, IdempotencyKey, PlanningDep, PlantIdPath, RecordIdPath, StoreDep, TenantDep
from ..idempotency import body_hash, idempotent
from ..links import PageLinks, PageLinksDep

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["plans"])


@router.post("/{plant_id}/plan", status_code=201, response_model=PlanPublic, responses={
    201: {"description": "Planned", "links": {
        "path": {"operationId": "path-plan_path", "requestBody": {"views": "$response.body#/views"}},
        "get_plan": {"operationId": "plans-get_plan", "parameters": {
            "plant_id": "$response.body#/plant_id", "plan_id": "$response.body#/id"}}}},
    **responses(404, 413, 503, 504)})
async def plan(plant_id: PlantIdPath, body: PlanCreate, ctx: PlanningDep, links: PageLinksDep,
               idempotency_key: IdempotencyKey = None):
    """Plan one cycle: the fewest views that cover the approximation, with poses and coverage.

    Plans from a stored registration (``registration_id``) or registers an inline ``observation``
    first (that registration is stored and its id returned). ``include_path`` adds the order.
    ``page_url`` is the plan's 3D page as a signed link.
    """
    async def compute() -> tuple[int, dict[str, Any]]:
        record = await planning.plan(ctx, plant_id, body)
        return 201, jsonable_encoder(PlanPublic.model_validate(record.result))

    return await idempotent(ctx, f"plan:{plant_id}", idempotency_key, body_hash(body.model_dump_json()), compute,
                            annotate=lambda p: {**p, "page_url": links.plan(plant_id, p["id"])})


@router.get("/{plant_id}/plans", responses=responses(404))
def list_plans(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, links: PageLinksDep, limit: Limit = 50,
               offset: Offset = 0) -> PlansPublic:
    """The plant's latest plans, newest first (``count``: all it keeps)."""
    plans, count = store.list_plans(tenant, plant_id, limit=limit, offset=offset)
    return PlansPublic(data=[plan_public(p.result, links) for p in plans], count=count)


@router.get("/{plant_id}/plans/{plan_id}", responses=responses(404))
def get_plan(plant_id: PlantIdPath, plan_id: RecordIdPath, tenant: TenantDep, store: StoreDep,
             links: PageLinksDep) -> PlanPublic:
    """One plan, with a fresh ``page_url``."""
    return plan_public(store.get_plan(tenant, plant_id, plan_id).result, links)


def plan_public(result: dict[str, Any], links: PageLinks) -> PlanPublic:
    return PlanPublic.model_validate({**result, "page_url": links.plan(result["plant_id"], result["id"])})


@router.post("/{plant_id}/nbv", responses=responses(404, 413, 503, 504))
async def next_best_view(plant_id: PlantIdPath, body: NBVCreate, ctx: PlanningDep) -> NBVPublic:
    """The next best view: ``prior_guided`` (needs the plant's prior) or ``information_gain``
    (no prior; for a plant's first cycle, the plant need not exist yet)."""
    return await planning.next_best_view(ctx, plant_id, body)
