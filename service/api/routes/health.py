"""Liveness, readiness and metrics (no authentication, outside /v1)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from ...models import HealthPublic, ReadyPublic
from ..deps import MetricsDep, PoolDep, StoreDep

router = APIRouter(tags=["health"])


@router.get("/healthz")
async def healthz() -> HealthPublic:
    """Liveness: the server answers (no database, no workers); stays fast while plans run."""
    return HealthPublic(status="ok")


@router.get("/readyz", responses={503: {"model": ReadyPublic, "description": "Not ready"}})
async def readyz(store: StoreDep, pool: PoolDep) -> ReadyPublic:
    """Readiness: the database and the blob store answer and the planning processes have started;
    ``reason`` says what is missing."""
    database = await run_in_threadpool(store.ping)
    version = await run_in_threadpool(store.schema_version) if database else None
    blob_problem = await run_in_threadpool(store.check_blobs)
    reasons = [*([] if database else ["database unreachable"]), *([blob_problem] if blob_problem else []),
               *([] if pool.ready else ["planning processes starting"])]
    body = ReadyPublic(status="not_ready" if reasons else "ready", database=database, workers=pool.ready,
                       schema_version=version, blob_store=blob_problem is None, reason="; ".join(reasons) or None)
    if body.status != "ready":
        return JSONResponse(body.model_dump(), status_code=503)  # type: ignore[return-value]
    return body


@router.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}},
                                                                  "description": "Prometheus exposition"}})
async def metrics(metrics: MetricsDep) -> Response:
    """Prometheus metrics: request latency, plan stage durations, solver statuses, queue depth."""
    return Response(metrics.render(), media_type="text/plain; version=0.0.4; charset=utf-8")
