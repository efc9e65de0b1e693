"""``POST /v1/path``: order views into a short open path (no plant needed)."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter

from ...errors import APIError, responses
from ...models import PathCreate, PathPublic
from ... import tasks
from ..viewspaces import check_view_ids
from ..deps import API_PREFIX, MetricsDep, PoolDep, SettingsDep, TenantDep

router = APIRouter(prefix=f"{API_PREFIX}/path", tags=["path"])


@router.post("", responses=responses(413, 503, 504))
async def plan_path(body: PathCreate, tenant: TenantDep, settings: SettingsDep, pool: PoolDep,
                    metrics: MetricsDep) -> PathPublic:
    """Shortest open path through ``views`` from ``start`` (exact up to 15 views, routing beyond)."""
    if len(body.views) > settings.max_views:
        raise APIError(422, "too_many_views", f"{len(body.views)} views exceed the limit of {settings.max_views}")
    ids = [v.id for v in body.views]
    check_view_ids(ids, body.start)
    positions = np.array([v.position for v in body.views], dtype=np.float64)
    start = ids.index(body.start) if body.start is not None else None
    result = await pool.run(tasks.path_task, positions, ids, start, body.metric, body.center, body.radius,
                            timeout_s=settings.request_timeout_s)
    metrics.observe_stages({"path": result.pop("seconds")})
    return PathPublic.model_validate(result)
