"""Dependency aliases of the routes (``Annotated[...]``, as in the FastAPI template)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from ..compute import ComputePool
from ..core.config import Settings
from ..errors import APIError
from ..metrics import Metrics
from ..models import MAX_INT, PLANT_ID_PATTERN
from ..planning import Context
from ..storage import Store

#: Tenant of every request when authentication is off (``tpvp serve --no-auth``).
NO_AUTH_TENANT = "local"

#: Prefix of the versioned API.
API_PREFIX = "/v1"

_bearer = HTTPBearer(auto_error=False, description="An API key from `tpvp keys create`.")


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_pool(request: Request) -> ComputePool:
    return request.app.state.pool


def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
PoolDep = Annotated[ComputePool, Depends(get_pool)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]


async def get_tenant(request: Request, settings: SettingsDep, store: StoreDep,
                     credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> str:
    """The tenant of the request's API key; 401 ``unauthorized`` without a valid one. The key's id
    is kept as ``request.state.key_id`` (None without authentication) to sign page links."""
    request.state.key_id = None
    if not settings.auth:
        return NO_AUTH_TENANT
    challenge = {"WWW-Authenticate": "Bearer"}
    if credentials is None or credentials.scheme.lower() != "bearer" or not credentials.credentials:
        raise APIError(401, "unauthorized", "missing API key: send Authorization: Bearer <key>", headers=challenge)
    found = await run_in_threadpool(store.key_of, credentials.credentials)
    if found is None:
        raise APIError(401, "unauthorized", "invalid or revoked API key", headers=challenge)
    request.state.key_id, tenant = found
    return tenant


TenantDep = Annotated[str, Depends(get_tenant)]
PlantIdPath = Annotated[str, Path(pattern=PLANT_ID_PATTERN, max_length=64, description="Plant id inside the tenant.")]
RecordIdPath = Annotated[str, Path(pattern=PLANT_ID_PATTERN, max_length=64, description="Id of a registration or plan (`reg_...`, `plan_...`).")]
VersionPath = Annotated[int, Path(ge=1, le=MAX_INT, description="Prior version number (1, 2, ...).")]
PriorVersionQuery = Annotated[int | None, Query(ge=1, le=MAX_INT, description="With a binary body: prior version (latest when omitted).")]
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=128, pattern=r"^[A-Za-z0-9._:-]{1,128}$",
                                              description="Retries with the same key replay the stored result.")]


def get_planning(tenant: TenantDep, store: StoreDep, settings: SettingsDep, pool: PoolDep,
                 metrics: MetricsDep) -> Context:
    """The :class:`~tpvp_service.planning.Context` of a planning request."""
    return Context(tenant, store, settings, pool, metrics)


PlanningDep = Annotated[Context, Depends(get_planning)]

#: Paging of the list routes.
Limit = Annotated[int, Query(ge=1, le=200, description="Page size.")]
Offset = Annotated[int, Query(ge=0, le=MAX_INT, description="Items to skip.")]
