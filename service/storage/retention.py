"""How much history a plant keeps: the :class:`Retention` settings, a tenant's own, and pruning.

Counts are applied on every insert, ages on insert and by ``gc``. The latest prior version is
never pruned. Pruning runs inside the inserting transaction and hands the blob keys it frees to a
:class:`~.references.Freed`, whose blobs go once that transaction commits.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import ColumnElement, Connection, Table, delete, insert, select

from . import schema as s
from .references import Freed
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend

#: Registrations and plans kept per plant by default (older ones are pruned on insert).
KEEP_LATEST = 20


@dataclasses.dataclass(frozen=True)
class Retention:
    """How much history each plant keeps; ``None`` keeps everything of that kind.

    The latest prior version is never pruned. Counts are applied on every insert, ages on insert
    and by :meth:`Store.gc`. The store's ``retention`` is every tenant's default; a tenant may
    have its own (:meth:`Store.set_retention`).
    """

    prior_versions: int | None = None
    prior_max_age_s: float | None = None
    registrations: int | None = KEEP_LATEST
    registration_max_age_s: float | None = None
    plans: int | None = KEEP_LATEST

    def __post_init__(self) -> None:
        for name in ("prior_versions", "registrations", "plans"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name}: keep at least 1 (or None for all), got {value}")
        for name in ("prior_max_age_s", "registration_max_age_s"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"{name}: must be positive (or None for no age limit), got {value}")


# -- a tenant's own retention ----------------------------------------------------------------


def set_retention(db: Backend, tenant: str, retention: Retention | None) -> None:
    """Give ``tenant`` its own retention, or (``None``) return it to the default."""
    t = s.tenant_retention
    with db.transaction() as conn:
        conn.execute(delete(t).where(t.c.tenant == tenant))
        if retention is not None:
            conn.execute(insert(t).values(tenant=tenant, updated_at=utcnow(), **dataclasses.asdict(retention)))


def retention_for(db: Backend, tenant: str) -> tuple[Retention, bool]:
    """The retention of ``tenant``'s plants, and whether it is the tenant's own."""
    with db.read() as conn:
        own = _own_retention(conn, tenant)
    return own or db.retention, own is not None


def list_retention(db: Backend) -> dict[str, Retention]:
    """Every tenant that has its own retention."""
    t = s.tenant_retention
    with db.read() as conn:
        return {r.tenant: _retention_of(r) for r in conn.execute(select(t).order_by(t.c.tenant))}


def tenant_retention(db: Backend, conn: Connection, tenant: str) -> Retention:
    """The retention of ``tenant``'s plants, read in ``conn`` (the transaction about to prune)."""
    return _own_retention(conn, tenant) or db.retention


def _own_retention(conn: Connection, tenant: str) -> Retention | None:
    t = s.tenant_retention
    row = conn.execute(select(t).where(t.c.tenant == tenant)).first()
    return _retention_of(row) if row is not None else None


def _retention_of(row: Any) -> Retention:
    return Retention(**{f.name: getattr(row, f.name) for f in dataclasses.fields(Retention)})


# -- pruning ---------------------------------------------------------------------------------


def newest_ids(conn: Connection, table: Table, where: Sequence[ColumnElement[bool]], *, keep: int | None,
               since: datetime | None = None, order: Sequence[Any] | None = None) -> list[str]:
    """The ids of the rows of ``table`` matching ``where`` that stay: the newest ``keep`` (None:
    any number) created at ``since`` or later (None: any age). ``order`` ranks them, newest first
    (default: by ``created_at``, ties by ``id``)."""
    c = table.c
    kept = select(c.id).where(*where).order_by(*(order or (c.created_at.desc(), c.id)))
    if keep is not None:
        kept = kept.limit(keep)
    if since is not None:
        kept = kept.where(c.created_at >= since)
    return [r[0] for r in conn.execute(kept)]


def prune_registrations(conn: Connection, tenant: str, plant_id: str, retention: Retention, freed: Freed) -> None:
    """Keep the plant's newest registrations within ``retention`` (their blob keys to ``freed``)."""
    keep, age = retention.registrations, retention.registration_max_age_s
    if keep is None and age is None:
        return
    rows = conn.execute(_beyond(conn, s.registrations, tenant, plant_id, keep, age)
                        .returning(s.registrations.c.blob_key)).scalars().all()
    freed.keys.update(rows)
    freed.registrations += len(rows)


def prune_plans(conn: Connection, tenant: str, plant_id: str, retention: Retention) -> None:
    """Keep the plant's newest ``retention.plans`` plans."""
    if retention.plans is not None:
        conn.execute(_beyond(conn, s.plans, tenant, plant_id, retention.plans, None))


def _beyond(conn: Connection, table: Table, tenant: str, plant_id: str, keep: int | None, age: float | None):
    """The delete of the plant's rows of ``table`` beyond the newest ``keep`` and ``age`` seconds."""
    where = s.of_plant(table, tenant, plant_id)
    since = utcnow() - timedelta(seconds=age) if age is not None else None
    return delete(table).where(*where, table.c.id.not_in(newest_ids(conn, table, where, keep=keep, since=since)))


def prune_versions(conn: Connection, tenant: str, plant_id: str, latest: int, now: datetime,
                   freed: Freed, retention: Retention) -> None:
    """Drop the versions beyond ``retention`` (never ``latest``), collecting their blob keys."""
    v = s.prior_versions.c
    keep, age = retention.prior_versions, retention.prior_max_age_s
    if keep is None and age is None:
        return
    rows = conn.execute(select(v.version, v.created_at, v.blob_key).where(
        *s.of_plant(s.prior_versions, tenant, plant_id)).order_by(v.version.desc())).all()
    cutoff = now - timedelta(seconds=age) if age is not None else None
    drop = [r for i, r in enumerate(rows) if r.version != latest and (
        (keep is not None and i >= keep) or (cutoff is not None and aware(r.created_at) < cutoff))]
    if drop:
        conn.execute(delete(s.prior_versions).where(*s.of_plant(s.prior_versions, tenant, plant_id),
                                                    v.version.in_([r.version for r in drop])))
        freed.keys.update(r.blob_key for r in drop)
        freed.versions += len(drop)
