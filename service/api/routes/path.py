"""``POST /v1/path``: order views into a short open path (no plant needed)."""

from __future__ import annotations

from fastapi import APIRouter

from ... import planning
from ...errors import responses
from ...models import PathCreate, PathPublic
from ..deps import API_PREFIX, PlanningDep

router = APIRouter(prefix=f"{API_PREFIX}/path", tags=["path"])


@router.post("", responses=responses(413, 503, 504))
async def plan_path(body: PathCreate, ctx: PlanningDep) -> PathPublic:
    """Shortest open path through ``views`` from ``start`` (exact up to 15 views, routing beyond)."""
    return PathPublic.model_validate((await planning.path(ctx, body)).summary())
