"""Plants and their prior histories: the versioned clouds P of each plant, with ETag preconditions.

A version is written "blob first, then the metadata row in one transaction", so a crash never
leaves a half-written version: at most an unreferenced blob, which ``gc`` removes. An
ETag-conditional replace is a compare-and-set on the plant's ``latest_version``: of two writers
holding the same ETag exactly one wins, the other gets :class:`PreconditionFailed`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import Connection, delete, func, insert, select, update
from sqlalchemy.exc import IntegrityError

from tpvp.fingerprint import tag_matches, version_tag

from . import schema as s
from .codec import PRIOR_LEVEL, decode_points, encode_points, namespace, points_sha256
from .errors import NotFound, PreconditionFailed, PreconditionRequired
from .references import Freed, drop_unreferenced
from .retention import prune_versions, tenant_retention
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend


@dataclass(frozen=True)
class PriorVersionRecord:
    plant_id: str
    version: int
    created_at: datetime
    label: str | None
    point_count: int
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    sha256: str
    stored_bytes: int | None = None

    @property
    def etag(self) -> str:
        return version_tag(self.version, self.sha256)


@dataclass(frozen=True)
class PlantRecord:
    plant_id: str
    created_at: datetime
    updated_at: datetime
    latest_version: int
    latest_registration_id: str | None
    latest_plan_id: str | None
    prior: PriorVersionRecord


_VERSION_COLUMNS = [c for c in s.prior_versions.c if c.name != "blob_key"]


# -- writing ---------------------------------------------------------------------------------


def put_prior(db: Backend, tenant: str, plant_id: str, points: np.ndarray, *, label: str | None = None,
              if_match: str | None = None, if_none_match: str | None = None) -> tuple[PriorVersionRecord, bool]:
    """Append a prior version; returns it and whether the plant was created.

    Raises :class:`PreconditionFailed` on a stale ``if_match`` (or ``if_none_match="*"`` when
    the plant exists) and :class:`PreconditionRequired` when replacing without ``if_match``.
    The cloud's blob is written first (after a cheap check of the preconditions, so a refused
    write uploads nothing), then the version row in one transaction that checks them again.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    sha = points_sha256(points)
    now = utcnow()
    lo, hi = points.min(axis=0), points.max(axis=0)
    check_prior_write(db, tenant, plant_id, if_match=if_match, if_none_match=if_none_match)
    data = encode_points(points, level=PRIOR_LEVEL)
    key = db.put_blob(namespace(tenant, plant_id), data)
    freed = Freed()
    try:
        with db.transaction() as conn:
            row = _plant_row(conn, tenant, plant_id, lock=True)
            _check_replace(conn, tenant, plant_id, if_match, if_none_match, row=row)
            version, created = _bump(conn, tenant, plant_id, row, now)
            conn.execute(insert(s.prior_versions).values(
                tenant=tenant, plant_id=plant_id, version=version, created_at=now, label=label,
                point_count=len(points), min_x=float(lo[0]), min_y=float(lo[1]), min_z=float(lo[2]),
                max_x=float(hi[0]), max_y=float(hi[1]), max_z=float(hi[2]), sha256=sha, blob_key=key,
                stored_bytes=len(data)))
            prune_versions(conn, tenant, plant_id, version, now, freed, tenant_retention(db, conn, tenant))
    except IntegrityError as exc:  # a concurrent writer created the plant or the version first
        raise PreconditionFailed(f"plant {plant_id!r} changed concurrently") from exc
    drop_unreferenced(db, freed.keys)
    return PriorVersionRecord(plant_id, version, now, label, len(points), tuple(map(float, lo)),
                              tuple(map(float, hi)), sha, len(data)), created


def _bump(conn: Connection, tenant: str, plant_id: str, row: Any, now: datetime) -> tuple[int, bool]:
    """The plant's next version number (creating its row, ``row`` None, at version 1), and
    whether it was created; :class:`PreconditionFailed` when another writer bumped it first."""
    if row is None:
        conn.execute(insert(s.plants).values(tenant=tenant, plant_id=plant_id, created_at=now, updated_at=now,
                                             latest_version=1))
        return 1, True
    version = row.latest_version + 1
    res = conn.execute(update(s.plants).where(*s.of_plant(s.plants, tenant, plant_id),
                                              s.plants.c.latest_version == row.latest_version)
                       .values(latest_version=version, updated_at=now))
    if res.rowcount != 1:
        raise PreconditionFailed(f"plant {plant_id!r} changed concurrently")
    return version, False


def check_prior_write(db: Backend, tenant: str, plant_id: str, *, if_match: str | None = None,
                      if_none_match: str | None = None) -> None:
    """The preconditions of :meth:`put_prior` alone (before work whose result would be refused)."""
    with db.read() as conn:
        _check_replace(conn, tenant, plant_id, if_match, if_none_match)


def _check_replace(conn: Connection, tenant: str, plant_id: str, if_match: str | None,
                   if_none_match: str | None, *, row: Any = ...) -> None:
    """The preconditions of a prior write against the plant ``row`` (read here when not given)."""
    if row is ...:
        row = _plant_row(conn, tenant, plant_id)
    if row is None:
        if if_match is not None:
            raise PreconditionFailed(f"plant {plant_id!r} does not exist (If-Match given)")
        return
    current = version_row(conn, tenant, plant_id, row.latest_version)
    if if_none_match is not None and if_none_match.strip() == "*":
        raise PreconditionFailed(f"plant {plant_id!r} already exists (If-None-Match: *)")
    if if_match is None:
        raise PreconditionRequired(f"plant {plant_id!r} exists: send If-Match with its ETag to replace the prior")
    _check_etag(current, if_match)


def _check_etag(current: PriorVersionRecord, if_match: str) -> None:
    if not tag_matches(if_match, current.etag):
        raise PreconditionFailed(f"If-Match does not match the current version {current.version} of "
                                 f"{current.plant_id!r}")


def delete_plant(db: Backend, tenant: str, plant_id: str, *, if_match: str | None = None) -> None:
    """Delete a plant with its history, registrations, plans, scans and their blobs (a plant
    that has scans but no prior yet, a first cycle, is deleted too)."""
    freed = Freed()
    with db.transaction() as conn:
        row = _plant_row(conn, tenant, plant_id, lock=True)
        has_scans = conn.execute(select(s.scans.c.id).where(*s.of_plant(s.scans, tenant, plant_id))
                                 .limit(1)).first() is not None
        if row is None and (not has_scans or if_match is not None):
            raise NotFound("plant", plant_id)
        if if_match is not None:
            _check_etag(version_row(conn, tenant, plant_id, row.latest_version), if_match)
        for table, column in s.BLOB_REFERENCES:
            keys = select(table.c[column]).where(*s.of_plant(table, tenant, plant_id))
            freed.keys.update(conn.execute(keys).scalars())
        for table in (s.scan_frames, s.scans, s.plans, s.registrations, s.prior_versions, s.plants):
            conn.execute(delete(table).where(*s.of_plant(table, tenant, plant_id)))
    drop_unreferenced(db, freed.keys)


def touch_plant(conn: Connection, tenant: str, plant_id: str, **values: Any) -> None:
    """Set ``values`` on the plant's row (``NotFound`` when there is none)."""
    res = conn.execute(update(s.plants).where(*s.of_plant(s.plants, tenant, plant_id)).values(**values))
    if res.rowcount != 1:
        raise NotFound("plant", plant_id)


# -- reading ---------------------------------------------------------------------------------


def get_plant(db: Backend, tenant: str, plant_id: str) -> PlantRecord:
    with db.read() as conn:
        row = _plant_row(conn, tenant, plant_id)
        if row is None:
            raise NotFound("plant", plant_id)
        return _plant(row, version_row(conn, tenant, plant_id, row.latest_version))


def list_plants(db: Backend, tenant: str, *, limit: int, offset: int) -> tuple[list[PlantRecord], int]:
    p, v = s.plants.c, s.prior_versions.c
    q = (select(s.plants, *[c.label(f"v_{c.name}") for c in _VERSION_COLUMNS])
         .join(s.prior_versions, (v.tenant == p.tenant) & (v.plant_id == p.plant_id) & (v.version == p.latest_version))
         .where(p.tenant == tenant).order_by(p.plant_id).limit(limit).offset(offset))
    with db.read() as conn:
        count = conn.execute(select(func.count()).select_from(s.plants).where(p.tenant == tenant)).scalar_one()
        return [_plant(r, _version(r._mapping, "v_")) for r in conn.execute(q)], count


def list_versions(db: Backend, tenant: str, plant_id: str, *, limit: int,
                  offset: int) -> tuple[list[PriorVersionRecord], int]:
    where = s.of_plant(s.prior_versions, tenant, plant_id)
    get_plant(db, tenant, plant_id)
    with db.read() as conn:
        count = conn.execute(select(func.count()).select_from(s.prior_versions).where(*where)).scalar_one()
        rows = conn.execute(select(*_VERSION_COLUMNS).where(*where)
                            .order_by(s.prior_versions.c.version).limit(limit).offset(offset))
        return [_version(r._mapping) for r in rows], count


def get_version(db: Backend, tenant: str, plant_id: str, version: int | None = None) -> PriorVersionRecord:
    """A version's metadata (the latest when ``version`` is None)."""
    if version is None:
        return get_plant(db, tenant, plant_id).prior
    with db.read() as conn:
        return version_row(conn, tenant, plant_id, version)


def load_prior(db: Backend, tenant: str, plant_id: str,
               version: int | None = None) -> tuple[PriorVersionRecord, np.ndarray]:
    """A version's metadata and float64 (N, 3) points (the latest when ``version`` is None)."""
    record = get_version(db, tenant, plant_id, version)
    v = s.prior_versions.c
    with db.read() as conn:
        key = conn.execute(select(v.blob_key).where(*s.of_plant(s.prior_versions, tenant, plant_id),
                                                    v.version == record.version)).scalar()
    if key is None:
        raise NotFound("prior_version", f"{plant_id}/{record.version}")
    return record, decode_points(db.blobs.get(key))


def version_row(conn: Connection, tenant: str, plant_id: str, version: int) -> PriorVersionRecord:
    """One version's metadata, read in ``conn``; ``NotFound("prior_version")`` when it is not there."""
    row = conn.execute(select(*_VERSION_COLUMNS).where(*s.of_plant(s.prior_versions, tenant, plant_id),
                                                       s.prior_versions.c.version == version)).first()
    if row is None:
        raise NotFound("prior_version", f"{plant_id}/{version}")
    return _version(row._mapping)


def _plant_row(conn: Connection, tenant: str, plant_id: str, *, lock: bool = False) -> Any:
    """The plant's row, or None (``lock``: locked until the transaction ends)."""
    query = select(s.plants).where(*s.of_plant(s.plants, tenant, plant_id))
    return conn.execute(query.with_for_update() if lock else query).first()


def _version(m: Mapping[str, Any], prefix: str = "") -> PriorVersionRecord:
    """The record of a version's columns, named ``prefix`` + column name in ``m``."""
    def col(name: str) -> Any:
        return m[prefix + name]

    stored = col("stored_bytes")
    return PriorVersionRecord(
        plant_id=col("plant_id"), version=col("version"), created_at=aware(col("created_at")), label=col("label"),
        point_count=int(col("point_count")), bbox_min=(col("min_x"), col("min_y"), col("min_z")),
        bbox_max=(col("max_x"), col("max_y"), col("max_z")), sha256=col("sha256"),
        stored_bytes=int(stored) if stored is not None else None)


def _plant(row: Any, prior: PriorVersionRecord) -> PlantRecord:
    return PlantRecord(row.plant_id, aware(row.created_at), aware(row.updated_at), row.latest_version,
                       row.latest_registration_id, row.latest_plan_id, prior)
