"""API keys and the tenants they name.

A key's secret is shown once, when it is created; the store keeps its SHA-256 and a short prefix
(for telling keys apart in listings), never the secret itself.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import insert, select, update

from . import schema as s
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend


@dataclass(frozen=True)
class KeyRecord:
    id: str
    tenant: str
    name: str | None
    prefix: str
    created_at: datetime
    revoked_at: datetime | None


def hash_key(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def create_key(db: Backend, tenant: str, name: str | None = None) -> tuple[KeyRecord, str]:
    """A new key of ``tenant``; returns the record and the secret (shown once, never stored)."""
    key_id = "key_" + secrets.token_hex(6)
    secret = f"tpvp_{secrets.token_urlsafe(32)}"
    record = KeyRecord(key_id, tenant, name, secret[:12], utcnow(), None)
    with db.transaction() as conn:
        conn.execute(insert(s.api_keys).values(
            id=key_id, tenant=tenant, name=name, prefix=record.prefix, key_hash=hash_key(secret),
            created_at=record.created_at, revoked_at=None))
    return record, secret


def list_keys(db: Backend, tenant: str | None = None) -> list[KeyRecord]:
    q = select(s.api_keys).order_by(s.api_keys.c.created_at)
    if tenant is not None:
        q = q.where(s.api_keys.c.tenant == tenant)
    with db.read() as conn:
        return [_key(r) for r in conn.execute(q)]


def revoke_key(db: Backend, key_id: str) -> bool:
    k = s.api_keys.c
    with db.transaction() as conn:
        res = conn.execute(update(s.api_keys).where(k.id == key_id, k.revoked_at.is_(None)).values(revoked_at=utcnow()))
        return res.rowcount == 1


def tenant_of(db: Backend, secret: str) -> str | None:
    """The tenant of a valid, unrevoked key, else None."""
    found = key_of(db, secret)
    return None if found is None else found[1]


def key_of(db: Backend, secret: str) -> tuple[str, str] | None:
    """``(key id, tenant)`` of a valid, unrevoked key, else None."""
    k = s.api_keys.c
    with db.read() as conn:
        row = conn.execute(select(k.id, k.tenant).where(k.key_hash == hash_key(secret), k.revoked_at.is_(None))).first()
    return None if row is None else (row.id, row.tenant)


def key_active(db: Backend, key_id: str, tenant: str) -> bool:
    """True while key ``key_id`` exists, is unrevoked and belongs to ``tenant``."""
    k = s.api_keys.c
    with db.read() as conn:
        row = conn.execute(select(k.id).where(k.id == key_id, k.tenant == tenant, k.revoked_at.is_(None))).first()
    return row is not None


def _key(row: Any) -> KeyRecord:
    return KeyRecord(row.id, row.tenant, row.name, row.prefix, aware(row.created_at),
                     aware(row.revoked_at) if row.revoked_at else None)
