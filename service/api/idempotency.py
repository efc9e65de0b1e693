"""``Idempotency-Key`` on POST: a retry replays the stored answer; the same key with another body
is 422 (:func:`tpvp.handlers.idempotent` over the store)."""

from __future__ import annotations

import hashlib
from typing import Any, Awaitable, Callable

from fastapi.responses import JSONResponse

from tpvp.handlers import idempotent as kept_once

from ..planning import Context, ServiceStorage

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


async def idempotent(ctx: Context, scope: str, key: str | None, digest: str,
                     compute: Callable[[], Awaitable[tuple[int, dict[str, Any]]]], *,
                     annotate: Annotate = _same) -> JSONResponse:
    """Run ``compute`` (``(status, JSON payload)``) once per (tenant, scope, key); later calls
    replay its stored answer.

    ``annotate`` adds what belongs to this answer only (a freshly signed page link) to the
    answer, first or replayed; the stored answer never has it."""
    (status, payload), replayed = await kept_once(ServiceStorage(ctx), scope, key, digest, compute)
    return JSONResponse(annotate(payload), status_code=status, headers={REPLAY_HEADER: "true"} if replayed else None)
