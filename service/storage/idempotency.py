"""Idempotency: the stored response of a request sent with an ``Idempotency-Key``, for its retries.

A result is kept per ``(tenant, scope, key)`` for ``ttl_s`` seconds together with the hash of the
request body, so a retry gets the first response and a different body under the same key can be
refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import delete, insert, select
from sqlalchemy.exc import IntegrityError

from . import schema as s
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend


@dataclass(frozen=True)
class IdempotentResult:
    body_hash: str
    status: int
    response: dict[str, Any]


def get_idempotent(db: Backend, tenant: str, scope: str, key: str, *, ttl_s: int) -> IdempotentResult | None:
    c = s.idempotency.c
    with db.read() as conn:
        row = conn.execute(select(s.idempotency).where(c.tenant == tenant, c.scope == scope, c.key == key)).first()
    if row is None or aware(row.created_at) < utcnow() - timedelta(seconds=ttl_s):
        return None
    return IdempotentResult(row.body_hash, row.status, json.loads(row.response))


def put_idempotent(db: Backend, tenant: str, scope: str, key: str, body_hash: str, status: int,
                   response: dict[str, Any], *, ttl_s: int) -> IdempotentResult:
    """Store a result; when a concurrent request stored one first, returns that one instead."""
    c = s.idempotency.c
    try:
        with db.transaction() as conn:
            conn.execute(delete(s.idempotency).where(
                c.tenant == tenant, c.scope == scope, c.key == key,
                c.created_at < utcnow() - timedelta(seconds=ttl_s)))
            conn.execute(insert(s.idempotency).values(tenant=tenant, scope=scope, key=key, body_hash=body_hash,
                                                      status=status, response=json.dumps(response),
                                                      created_at=utcnow()))
    except IntegrityError:
        stored = get_idempotent(db, tenant, scope, key, ttl_s=ttl_s)
        if stored is not None:
            return stored
        raise
    return IdempotentResult(body_hash, status, response)
