"""``Idempotency-Key`` on POST: a retry replays the stored result; the same key with another body is 422."""

from __future__ import annotations

import hashlib
from typing import Any, Awaitable, Callable

from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from ..core.config import Settings
from ..errors import APIError
from ..storage import IdempotentResult, Store

REPLAY_HEADER = "Idempotent-Replayed"


def body_hash(*parts: bytes | str) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode() if isinstance(part, str) else part)
        h.update(b"\x00")
    return h.hexdigest()


Annotate = Callable[[dict[str, Any]], dict[str, Any]]


def _same(payload: dict[str, Any]) -> dict[str, Any]:
    return payload


def _replay(stored: IdempotentResult, digest: str, *, replayed: bool, annotate: Annotate) -> JSONResponse:
    if stored.body_hash != digest:
        raise APIError(422, "idempotency_key_reused", "this Idempotency-Key was used with a different request body")
    return JSONResponse(annotate(stored.response), status_code=stored.status,
                        headers={REPLAY_HEADER: "true"} if replayed else None)


async def idempotent(store: Store, settings: Settings, tenant: str, scope: str, key: str | None, digest: str,
                     compute: Callable[[], Awaitable[tuple[int, dict[str, Any]]]], *,
                     annotate: Annotate = _same) -> JSONResponse:
    """Run ``compute`` once per (tenant, scope, key); later calls replay its stored result.

    ``annotate`` adds what belongs to this answer only (a freshly signed page link) to the
    result, first or replayed; the stored result never has it."""
    if key is not None:
        stored = await run_in_threadpool(store.get_idempotent, tenant, scope, key, ttl_s=settings.idempotency_ttl_s)
        if stored is not None:
            return _replay(stored, digest, replayed=True, annotate=annotate)
    status, payload = await compute()
    if key is None:
        return JSONResponse(annotate(payload), status_code=status)
    stored = await run_in_threadpool(store.put_idempotent, tenant, scope, key, digest, status, payload,
                                     ttl_s=settings.idempotency_ttl_s)
    return _replay(stored, digest, replayed=stored.response is not payload, annotate=annotate)
