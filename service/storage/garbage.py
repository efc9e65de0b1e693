"""Garbage collection: the age retention applied to every plant, then the blobs no row names.

Only blobs older than a grace period are deleted: a write in flight has stored its blob and not
yet committed its row ("blob first, then metadata"), so a young blob may still become referenced.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING

from sqlalchemy import select

from . import schema as s
from .references import Freed, drop_unreferenced, referenced_keys
from .retention import prune_registrations, prune_versions, tenant_retention
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend


@dataclass(frozen=True)
class GcReport:
    """What :meth:`Store.gc` found and removed."""

    blobs: int
    referenced: int
    deleted: int
    deleted_bytes: int
    pruned_versions: int
    pruned_registrations: int
    dry_run: bool


def gc(db: Backend, *, grace_s: float = 3600.0, dry_run: bool = False) -> GcReport:
    """Apply the age retention to every plant, then delete the blobs no row refers to.

    Only blobs older than ``grace_s`` are deleted (see the module's docstring). ``dry_run``
    counts without deleting anything.
    """
    freed = Freed()
    if not dry_run:
        _prune_all(db, freed)
    listed = list(db.blobs.list())
    with db.read() as conn:
        referenced = referenced_keys(conn)
    cutoff = utcnow() - timedelta(seconds=grace_s)
    orphans = [b for b in listed if b.key not in referenced and aware(b.modified) < cutoff]
    if not dry_run:
        for blob in orphans:
            db.blobs.delete(blob.key)
    return GcReport(len(listed), len(referenced), len(orphans), sum(b.size for b in orphans),
                    freed.versions, freed.registrations, dry_run)


def _prune_all(db: Backend, freed: Freed) -> None:
    """Every plant's history within its tenant's retention (a transaction per plant)."""
    p = s.plants.c
    with db.read() as conn:
        plants = conn.execute(select(p.tenant, p.plant_id, p.latest_version)).all()
    for tenant, plant_id, latest in plants:
        with db.transaction() as conn:
            retention = tenant_retention(db, conn, tenant)
            prune_versions(conn, tenant, plant_id, latest, utcnow(), freed, retention)
            prune_registrations(conn, tenant, plant_id, retention, freed)
    drop_unreferenced(db, freed.keys)
