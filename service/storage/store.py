"""The store: metadata in SQL (SQLite embedded default, or PostgreSQL), clouds in a blob store.

Every write is "blob first, then the metadata row in one transaction", so a crash never leaves
a half-written prior version: at most an unreferenced blob, which :meth:`Store.gc` removes. An
ETag-conditional replace is a compare-and-set on the plant's ``latest_version``: of two writers
holding the same ETag exactly one wins, the other gets :class:`PreconditionFailed`. Blobs that
pruning or a deleted plant leaves unreferenced are deleted after the metadata commits.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import secrets
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Connection, create_engine, delete, event, func, insert, select, text, update
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError

from tpvp.fingerprint import tag_matches, version_tag

from . import schema as s
from .blobs import BlobStore, BlobUnavailable, FileBlobStore, blob_key
from .codec import (PRIOR_LEVEL, decode_frame_depth, decode_points, encode_frame_depth, encode_points, namespace,
                    points_sha256, registration_cloud, split_registration, storage_dtype)
from .errors import FusionStale, NotFound, NotFused, PreconditionFailed, PreconditionRequired, StoreError

log = logging.getLogger("tpvp.service")

#: Registrations and plans kept per plant by default (older ones are pruned on insert).
KEEP_LATEST = 20
#: Row plans kept per tenant by default (older ones are pruned on insert).
KEEP_ROW_PLANS = 200
#: Scans kept per plant by default (older ones are pruned when a scan is created).
KEEP_SCANS = 20


@dataclass(frozen=True)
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


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def _aware(t: datetime) -> datetime:
    return t if t.tzinfo is not None else t.replace(tzinfo=timezone.utc)


# ------------------------------------------------------------------------------------------
# Point-cloud blobs


def hash_key(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


# ------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class KeyRecord:
    id: str
    tenant: str
    name: str | None
    prefix: str
    created_at: datetime
    revoked_at: datetime | None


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


@dataclass(frozen=True)
class RegistrationRecord:
    id: str
    plant_id: str
    prior_version: int
    created_at: datetime
    result: dict[str, Any]


@dataclass(frozen=True)
class PlanRecord:
    id: str
    plant_id: str
    created_at: datetime
    result: dict[str, Any]


@dataclass(frozen=True)
class RowPlanRecord:
    id: str
    created_at: datetime
    result: dict[str, Any]


@dataclass(frozen=True)
class FrameRecord:
    """One stored depth frame of a scan; ``meta`` holds what was sent with it (view id, camera,
    position and orientation) and what was measured (size, valid pixels, the normalised pose)."""

    scan_id: str
    index: int
    created_at: datetime
    meta: dict[str, Any]


@dataclass(frozen=True)
class ScanRecord:
    """A scan: its camera (``tpvp`` ``Camera.to_dict``), depth scale and fusion overrides, its
    frames, and its last fusion's summary (``fusion``) covering the first ``fused_frames``."""

    id: str
    plant_id: str
    created_at: datetime
    label: str | None
    camera: dict[str, Any]
    depth_scale: float
    fusion_config: dict[str, Any]
    frame_count: int
    fused_frames: int | None
    fusion: dict[str, Any] | None
    frames: tuple[FrameRecord, ...] = ()

    @property
    def fusion_current(self) -> bool:
        """Whether the stored fusion covers exactly the scan's frames."""
        return self.fused_frames is not None and self.fused_frames == self.frame_count


@dataclass(frozen=True)
class IdempotentResult:
    body_hash: str
    status: int
    response: dict[str, Any]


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


@dataclass
class _Freed:
    """Blob keys a transaction stopped referencing (deleted once it commits) and what it pruned."""

    keys: set[str] = field(default_factory=set)
    versions: int = 0
    registrations: int = 0


def _version(row: Any) -> PriorVersionRecord:
    return PriorVersionRecord(
        plant_id=row.plant_id, version=row.version, created_at=_aware(row.created_at), label=row.label,
        point_count=int(row.point_count), bbox_min=(row.min_x, row.min_y, row.min_z),
        bbox_max=(row.max_x, row.max_y, row.max_z), sha256=row.sha256,
        stored_bytes=int(row.stored_bytes) if row.stored_bytes is not None else None)


_VERSION_COLUMNS = [c for c in s.prior_versions.c if c.name != "blob_key"]


class Store:
    """The service's persistence; thread-safe (one SQLAlchemy engine, a connection per call).

    ``blobs`` holds the clouds; without it, a SQLite file store keeps them in ``blobs/`` next to
    the database file (any other URL needs one for every cloud operation). ``retention`` bounds
    each plant's history.
    """

    def __init__(self, url: str, *, blobs: BlobStore | None = None, retention: Retention | None = None,
                 echo: bool = False) -> None:
        self.url = url
        self.is_sqlite = url.startswith("sqlite")
        self.retention = retention or Retention()
        self._blobs = blobs
        #: Clouds moved out of the database by the last :meth:`migrate` (priors, registrations).
        self.migrated: dict[str, int] = {}
        if self.is_sqlite:
            path = url.split("///", 1)[-1]
            if path and path != ":memory:":
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                if blobs is None:
                    self._blobs = FileBlobStore(Path(path).parent / "blobs")
            self.engine: Engine = create_engine(url, echo=echo, connect_args={"check_same_thread": False, "timeout": 30})
            _sqlite_events(self.engine)
        else:
            self.engine = create_engine(url, echo=echo, pool_pre_ping=True, pool_size=10, max_overflow=20)

    # -- connections -------------------------------------------------------------------------

    def _write(self):
        """A write transaction (``BEGIN IMMEDIATE`` on SQLite, so writers queue instead of failing)."""
        return self.engine.connect().execution_options(tpvp_immediate=True)

    @property
    def blobs(self) -> BlobStore:
        if self._blobs is None:
            raise StoreError(f"no blob store configured for {self.engine.url.render_as_string()}")
        return self._blobs

    def close(self) -> None:
        self.engine.dispose()
        if self._blobs is not None:
            self._blobs.close()

    # -- schema ------------------------------------------------------------------------------

    def migrate(self) -> int:
        """Create or migrate the schema to :data:`schema.SCHEMA_VERSION`; returns that version."""
        with self._write() as conn, conn.begin():
            if not self.is_sqlite:  # several replicas may start at once
                conn.execute(text("SELECT pg_advisory_xact_lock(7273770501)"))
            s.metadata.create_all(conn, checkfirst=True)
            current = conn.execute(select(func.max(s.schema_version.c.version))).scalar()
            if current is None:
                conn.execute(insert(s.schema_version).values(version=s.SCHEMA_VERSION, applied_at=utcnow()))
                return s.SCHEMA_VERSION
            if current > s.SCHEMA_VERSION:
                raise StoreError(f"store schema version {current} is newer than this service ({s.SCHEMA_VERSION})")
            for version in range(current + 1, s.SCHEMA_VERSION + 1):
                before, after = s.MIGRATIONS.get(version, ((), ()))
                for statement in before:
                    conn.execute(text(statement))
                if version == 2:
                    from .migration import move_clouds_to_blobs

                    self.migrated = move_clouds_to_blobs(conn, self.blobs)
                for statement in after:
                    conn.execute(text(statement))
                conn.execute(insert(s.schema_version).values(version=version, applied_at=utcnow()))
        return s.SCHEMA_VERSION

    def schema_version(self) -> int | None:
        with self.engine.connect() as conn:
            return conn.execute(select(func.max(s.schema_version.c.version))).scalar()

    def ping(self) -> bool:
        try:
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            return True
        except Exception:  # noqa: BLE001 - readiness reports any failure as not ready
            return False

    def prepare_blobs(self) -> None:
        """Create the S3 bucket when it is missing; an unreachable store is logged, not fatal
        (``/readyz`` reports it until it answers)."""
        from .blobs import S3BlobStore

        if isinstance(self._blobs, S3BlobStore):
            try:
                self._blobs.ensure_bucket()
            except BlobUnavailable as exc:
                log.warning("%s", exc)

    def check_blobs(self) -> str | None:
        """None when the blob store answers, else why not (for ``/readyz``)."""
        return self.blobs.check() if self._blobs is not None else "no blob store configured"

    # -- API keys ----------------------------------------------------------------------------

    def create_key(self, tenant: str, name: str | None = None) -> tuple[KeyRecord, str]:
        """A new key of ``tenant``; returns the record and the secret (shown once, never stored)."""
        key_id = "key_" + secrets.token_hex(6)
        secret = f"tpvp_{secrets.token_urlsafe(32)}"
        record = KeyRecord(key_id, tenant, name, secret[:12], utcnow(), None)
        with self._write() as conn, conn.begin():
            conn.execute(insert(s.api_keys).values(
                id=key_id, tenant=tenant, name=name, prefix=record.prefix, key_hash=hash_key(secret),
                created_at=record.created_at, revoked_at=None))
        return record, secret

    def list_keys(self, tenant: str | None = None) -> list[KeyRecord]:
        q = select(s.api_keys).order_by(s.api_keys.c.created_at)
        if tenant is not None:
            q = q.where(s.api_keys.c.tenant == tenant)
        with self.engine.connect() as conn:
            return [KeyRecord(r.id, r.tenant, r.name, r.prefix, _aware(r.created_at),
                              _aware(r.revoked_at) if r.revoked_at else None) for r in conn.execute(q)]

    def revoke_key(self, key_id: str) -> bool:
        with self._write() as conn, conn.begin():
            res = conn.execute(update(s.api_keys).where(s.api_keys.c.id == key_id, s.api_keys.c.revoked_at.is_(None))
                               .values(revoked_at=utcnow()))
            return res.rowcount == 1

    def tenant_of(self, secret: str) -> str | None:
        """The tenant of a valid, unrevoked key, else None."""
        found = self.key_of(secret)
        return None if found is None else found[1]

    def key_of(self, secret: str) -> tuple[str, str] | None:
        """``(key id, tenant)`` of a valid, unrevoked key, else None."""
        q = select(s.api_keys.c.id, s.api_keys.c.tenant).where(s.api_keys.c.key_hash == hash_key(secret),
                                                               s.api_keys.c.revoked_at.is_(None))
        with self.engine.connect() as conn:
            row = conn.execute(q).first()
        return None if row is None else (row.id, row.tenant)

    def key_active(self, key_id: str, tenant: str) -> bool:
        """True while key ``key_id`` exists, is unrevoked and belongs to ``tenant``."""
        q = select(s.api_keys.c.id).where(s.api_keys.c.id == key_id, s.api_keys.c.tenant == tenant,
                                          s.api_keys.c.revoked_at.is_(None))
        with self.engine.connect() as conn:
            return conn.execute(q).first() is not None

    # -- plants and priors -------------------------------------------------------------------

    def put_prior(self, tenant: str, plant_id: str, points: np.ndarray, *, label: str | None = None,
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
        with self.engine.connect() as conn:
            self._check_replace(conn, tenant, plant_id, if_match, if_none_match)
        data = encode_points(points, level=PRIOR_LEVEL)
        key = blob_key(namespace(tenant, plant_id), data)
        self.blobs.put(key, data)
        p = s.plants.c
        freed = _Freed()
        try:
            with self._write() as conn, conn.begin():
                row = conn.execute(select(s.plants).where(p.tenant == tenant, p.plant_id == plant_id)
                                   .with_for_update()).first()
                self._check_replace(conn, tenant, plant_id, if_match, if_none_match, row=row)
                if row is None:
                    version, created = 1, True
                    conn.execute(insert(s.plants).values(tenant=tenant, plant_id=plant_id, created_at=now,
                                                         updated_at=now, latest_version=1))
                else:
                    version, created = row.latest_version + 1, False
                    res = conn.execute(update(s.plants).where(p.tenant == tenant, p.plant_id == plant_id,
                                                              p.latest_version == row.latest_version)
                                       .values(latest_version=version, updated_at=now))
                    if res.rowcount != 1:
                        raise PreconditionFailed(f"plant {plant_id!r} changed concurrently")
                conn.execute(insert(s.prior_versions).values(
                    tenant=tenant, plant_id=plant_id, version=version, created_at=now, label=label,
                    point_count=len(points), min_x=float(lo[0]), min_y=float(lo[1]), min_z=float(lo[2]),
                    max_x=float(hi[0]), max_y=float(hi[1]), max_z=float(hi[2]), sha256=sha, blob_key=key,
                    stored_bytes=len(data)))
                self._prune_versions(conn, tenant, plant_id, version, now, freed, self._retention(conn, tenant))
        except IntegrityError as exc:  # a concurrent writer created the plant or the version first
            raise PreconditionFailed(f"plant {plant_id!r} changed concurrently") from exc
        self._drop_blobs(freed.keys)
        return PriorVersionRecord(plant_id, version, now, label, len(points), tuple(map(float, lo)),
                                  tuple(map(float, hi)), sha, len(data)), created

    def check_prior_write(self, tenant: str, plant_id: str, *, if_match: str | None = None,
                          if_none_match: str | None = None) -> None:
        """The preconditions of :meth:`put_prior` alone (before work whose result would be refused)."""
        with self.engine.connect() as conn:
            self._check_replace(conn, tenant, plant_id, if_match, if_none_match)

    def _check_replace(self, conn: Connection, tenant: str, plant_id: str, if_match: str | None,
                       if_none_match: str | None, *, row: Any = ...) -> None:
        """The preconditions of a prior write against the plant ``row`` (read here when not given)."""
        p = s.plants.c
        if row is ...:
            row = conn.execute(select(s.plants).where(p.tenant == tenant, p.plant_id == plant_id)).first()
        if row is None:
            if if_match is not None:
                raise PreconditionFailed(f"plant {plant_id!r} does not exist (If-Match given)")
            return
        current = self._version_row(conn, tenant, plant_id, row.latest_version)
        if if_none_match is not None and if_none_match.strip() == "*":
            raise PreconditionFailed(f"plant {plant_id!r} already exists (If-None-Match: *)")
        if if_match is None:
            raise PreconditionRequired(f"plant {plant_id!r} exists: send If-Match with its ETag to replace the prior")
        if not tag_matches(if_match, current.etag):
            raise PreconditionFailed(f"If-Match does not match the current version {current.version} of {plant_id!r}")

    def _version_row(self, conn: Connection, tenant: str, plant_id: str, version: int) -> PriorVersionRecord:
        v = s.prior_versions.c
        row = conn.execute(select(*_VERSION_COLUMNS).where(v.tenant == tenant, v.plant_id == plant_id,
                                                           v.version == version)).first()
        if row is None:
            raise NotFound("prior_version", f"{plant_id}/{version}")
        return _version(row)

    def get_plant(self, tenant: str, plant_id: str) -> PlantRecord:
        p = s.plants.c
        with self.engine.connect() as conn:
            row = conn.execute(select(s.plants).where(p.tenant == tenant, p.plant_id == plant_id)).first()
            if row is None:
                raise NotFound("plant", plant_id)
            prior = self._version_row(conn, tenant, plant_id, row.latest_version)
        return PlantRecord(row.plant_id, _aware(row.created_at), _aware(row.updated_at), row.latest_version,
                           row.latest_registration_id, row.latest_plan_id, prior)

    def list_plants(self, tenant: str, *, limit: int, offset: int) -> tuple[list[PlantRecord], int]:
        p, v = s.plants.c, s.prior_versions.c
        q = (select(s.plants, *[c.label(f"v_{c.name}") for c in _VERSION_COLUMNS])
             .join(s.prior_versions, (v.tenant == p.tenant) & (v.plant_id == p.plant_id) & (v.version == p.latest_version))
             .where(p.tenant == tenant).order_by(p.plant_id).limit(limit).offset(offset))
        with self.engine.connect() as conn:
            count = conn.execute(select(func.count()).select_from(s.plants).where(p.tenant == tenant)).scalar_one()
            out = []
            for r in conn.execute(q):
                m = r._mapping
                prior = PriorVersionRecord(
                    m["v_plant_id"], m["v_version"], _aware(m["v_created_at"]), m["v_label"], int(m["v_point_count"]),
                    (m["v_min_x"], m["v_min_y"], m["v_min_z"]), (m["v_max_x"], m["v_max_y"], m["v_max_z"]), m["v_sha256"])
                out.append(PlantRecord(r.plant_id, _aware(r.created_at), _aware(r.updated_at), r.latest_version,
                                       r.latest_registration_id, r.latest_plan_id, prior))
        return out, count

    def list_versions(self, tenant: str, plant_id: str, *, limit: int, offset: int) -> tuple[list[PriorVersionRecord], int]:
        v = s.prior_versions.c
        self.get_plant(tenant, plant_id)
        with self.engine.connect() as conn:
            count = conn.execute(select(func.count()).select_from(s.prior_versions)
                                 .where(v.tenant == tenant, v.plant_id == plant_id)).scalar_one()
            rows = conn.execute(select(*_VERSION_COLUMNS).where(v.tenant == tenant, v.plant_id == plant_id)
                                .order_by(v.version).limit(limit).offset(offset))
            return [_version(r) for r in rows], count

    def get_version(self, tenant: str, plant_id: str, version: int | None = None) -> PriorVersionRecord:
        """A version's metadata (the latest when ``version`` is None)."""
        if version is None:
            return self.get_plant(tenant, plant_id).prior
        with self.engine.connect() as conn:
            return self._version_row(conn, tenant, plant_id, version)

    def load_prior(self, tenant: str, plant_id: str, version: int | None = None) -> tuple[PriorVersionRecord, np.ndarray]:
        """A version's metadata and float64 (N, 3) points (the latest when ``version`` is None)."""
        record = self.get_version(tenant, plant_id, version)
        v = s.prior_versions.c
        with self.engine.connect() as conn:
            key = conn.execute(select(v.blob_key).where(v.tenant == tenant, v.plant_id == plant_id,
                                                        v.version == record.version)).scalar()
        if key is None:
            raise NotFound("prior_version", f"{plant_id}/{record.version}")
        return record, decode_points(self.blobs.get(key))

    def delete_plant(self, tenant: str, plant_id: str, *, if_match: str | None = None) -> None:
        """Delete a plant with its history, registrations, plans, scans and their blobs (a plant
        that has scans but no prior yet, a first cycle, is deleted too)."""
        freed = _Freed()
        with self._write() as conn, conn.begin():
            row = conn.execute(select(s.plants).where(s.plants.c.tenant == tenant, s.plants.c.plant_id == plant_id)
                               .with_for_update()).first()
            has_scans = conn.execute(select(s.scans.c.id).where(
                s.scans.c.tenant == tenant, s.scans.c.plant_id == plant_id).limit(1)).first() is not None
            if row is None and (not has_scans or if_match is not None):
                raise NotFound("plant", plant_id)
            if if_match is not None:
                current = self._version_row(conn, tenant, plant_id, row.latest_version)
                if not tag_matches(if_match, current.etag):
                    raise PreconditionFailed(f"If-Match does not match the current version {current.version} of {plant_id!r}")
            for table, column in s.BLOB_REFERENCES:
                freed.keys.update(conn.execute(select(table.c[column]).where(
                    table.c.tenant == tenant, table.c.plant_id == plant_id)).scalars())
            for table in (s.scan_frames, s.scans, s.plans, s.registrations, s.prior_versions, s.plants):
                conn.execute(delete(table).where(table.c.tenant == tenant, table.c.plant_id == plant_id))
        self._drop_blobs(freed.keys)

    def _prune_versions(self, conn: Connection, tenant: str, plant_id: str, latest: int, now: datetime,
                        freed: _Freed, retention: Retention) -> None:
        """Drop the versions beyond ``retention`` (never ``latest``), collecting their blob keys."""
        v = s.prior_versions.c
        keep, age = retention.prior_versions, retention.prior_max_age_s
        if keep is None and age is None:
            return
        rows = conn.execute(select(v.version, v.created_at, v.blob_key).where(
            v.tenant == tenant, v.plant_id == plant_id).order_by(v.version.desc())).all()
        cutoff = now - timedelta(seconds=age) if age is not None else None
        drop = [r for i, r in enumerate(rows) if r.version != latest and (
            (keep is not None and i >= keep) or (cutoff is not None and _aware(r.created_at) < cutoff))]
        if drop:
            conn.execute(delete(s.prior_versions).where(v.tenant == tenant, v.plant_id == plant_id,
                                                        v.version.in_([r.version for r in drop])))
            freed.keys.update(r.blob_key for r in drop)
            freed.versions += len(drop)

    def _drop_blobs(self, keys: set[str]) -> None:
        """Delete the blobs of ``keys`` that no row refers to any more (after the commit that freed
        them); a blob store that fails here leaves them to :meth:`gc`."""
        keys = {k for k in keys if k}
        if not keys:
            return
        with self.engine.connect() as conn:
            for table, column in s.BLOB_REFERENCES:
                keys -= set(conn.execute(select(table.c[column]).where(table.c[column].in_(keys))).scalars())
        for key in keys:
            try:
                self.blobs.delete(key)
            except BlobUnavailable as exc:
                log.warning("blob %s stays for tpvp gc: %s", key, exc)

    # -- registrations -----------------------------------------------------------------------

    def add_registration(self, tenant: str, plant_id: str, prior_version: int, result: dict[str, Any], *,
                         observation: np.ndarray, warped: np.ndarray, approximation: np.ndarray) -> RegistrationRecord:
        """Store a registration: its three clouds as one blob (see :func:`codec.registration_cloud`),
        in the precision of the observation (float32 scans give a float32 blob)."""
        reg_id = "reg_" + secrets.token_hex(8)
        now = utcnow()
        result = dict(result, id=reg_id, plant_id=plant_id, prior_version=prior_version, created_at=now.isoformat())
        cloud, layout = registration_cloud(observation, warped, approximation)
        if storage_dtype(observation) == "<f4":
            cloud = cloud.astype(np.float32)
        data = encode_points(cloud)
        key = blob_key(namespace(tenant, plant_id), data)
        self.blobs.put(key, data)
        freed = _Freed()
        with self._write() as conn, conn.begin():
            self._touch(conn, tenant, plant_id, latest_registration_id=reg_id)
            conn.execute(insert(s.registrations).values(
                id=reg_id, tenant=tenant, plant_id=plant_id, prior_version=prior_version, created_at=now,
                result=json.dumps(result), blob_key=key, layout=json.dumps(layout), stored_bytes=len(data)))
            self._prune(conn, s.registrations, tenant, plant_id, self._retention(conn, tenant), freed=freed)
        self._drop_blobs(freed.keys)
        return RegistrationRecord(reg_id, plant_id, prior_version, now, result)

    def get_registration(self, tenant: str, plant_id: str, reg_id: str) -> RegistrationRecord:
        r = s.registrations.c
        with self.engine.connect() as conn:
            row = conn.execute(select(r.id, r.plant_id, r.prior_version, r.created_at, r.result)
                               .where(r.tenant == tenant, r.plant_id == plant_id, r.id == reg_id)).first()
        if row is None:
            raise NotFound("registration", reg_id)
        return RegistrationRecord(row.id, row.plant_id, row.prior_version, _aware(row.created_at), json.loads(row.result))

    def load_registration(self, tenant: str, plant_id: str, reg_id: str) -> tuple[RegistrationRecord, dict[str, np.ndarray]]:
        """The record and its arrays ``observation``, ``warped``, ``approximation`` (float64 (N, 3))."""
        record = self.get_registration(tenant, plant_id, reg_id)
        r = s.registrations.c
        with self.engine.connect() as conn:
            row = conn.execute(select(r.blob_key, r.layout).where(r.id == reg_id)).first()
        if row is None:
            raise NotFound("registration", reg_id)
        return record, split_registration(decode_points(self.blobs.get(row.blob_key)), json.loads(row.layout))

    def list_registrations(self, tenant: str, plant_id: str) -> list[RegistrationRecord]:
        self.get_plant(tenant, plant_id)
        r = s.registrations.c
        with self.engine.connect() as conn:
            rows = conn.execute(select(r.id, r.plant_id, r.prior_version, r.created_at, r.result)
                                .where(r.tenant == tenant, r.plant_id == plant_id).order_by(r.created_at.desc(), r.id))
            return [RegistrationRecord(x.id, x.plant_id, x.prior_version, _aware(x.created_at), json.loads(x.result))
                    for x in rows]

    # -- plans -------------------------------------------------------------------------------

    def add_plan(self, tenant: str, plant_id: str, result: dict[str, Any]) -> PlanRecord:
        plan_id = "plan_" + secrets.token_hex(8)
        now = utcnow()
        result = dict(result, id=plan_id, plant_id=plant_id, created_at=now.isoformat())
        with self._write() as conn, conn.begin():
            self._touch(conn, tenant, plant_id, latest_plan_id=plan_id)
            conn.execute(insert(s.plans).values(id=plan_id, tenant=tenant, plant_id=plant_id, created_at=now,
                                                result=json.dumps(result)))
            self._prune(conn, s.plans, tenant, plant_id, self._retention(conn, tenant))
        return PlanRecord(plan_id, plant_id, now, result)

    def get_plan(self, tenant: str, plant_id: str, plan_id: str) -> PlanRecord:
        c = s.plans.c
        with self.engine.connect() as conn:
            row = conn.execute(select(s.plans).where(c.tenant == tenant, c.plant_id == plant_id, c.id == plan_id)).first()
        if row is None:
            raise NotFound("plan", plan_id)
        return PlanRecord(row.id, row.plant_id, _aware(row.created_at), json.loads(row.result))

    def list_plans(self, tenant: str, plant_id: str) -> list[PlanRecord]:
        self.get_plant(tenant, plant_id)
        c = s.plans.c
        with self.engine.connect() as conn:
            rows = conn.execute(select(s.plans).where(c.tenant == tenant, c.plant_id == plant_id)
                                .order_by(c.created_at.desc(), c.id))
            return [PlanRecord(x.id, x.plant_id, _aware(x.created_at), json.loads(x.result)) for x in rows]

    # -- row plans ---------------------------------------------------------------------------

    def add_row_plan(self, tenant: str, result: dict[str, Any], *, keep: int | None = KEEP_ROW_PLANS) -> RowPlanRecord:
        """Store a row plan of ``tenant``; only its newest ``keep`` row plans stay (None: all)."""
        plan_id = "rowplan_" + secrets.token_hex(8)
        now = utcnow()
        result = dict(result, id=plan_id, created_at=now.isoformat())
        c = s.row_plans.c
        with self._write() as conn, conn.begin():
            conn.execute(insert(s.row_plans).values(id=plan_id, tenant=tenant, created_at=now, result=json.dumps(result)))
            if keep is not None:
                kept = select(c.id).where(c.tenant == tenant).order_by(c.created_at.desc(), c.id).limit(keep)
                conn.execute(delete(s.row_plans).where(c.tenant == tenant,
                                                       c.id.not_in([r[0] for r in conn.execute(kept)])))
        return RowPlanRecord(plan_id, now, result)

    def get_row_plan(self, tenant: str, plan_id: str) -> RowPlanRecord:
        c = s.row_plans.c
        with self.engine.connect() as conn:
            row = conn.execute(select(s.row_plans).where(c.tenant == tenant, c.id == plan_id)).first()
        if row is None:
            raise NotFound("row_plan", plan_id)
        return RowPlanRecord(row.id, _aware(row.created_at), json.loads(row.result))

    def list_row_plans(self, tenant: str, *, limit: int, offset: int) -> tuple[list[RowPlanRecord], int]:
        """The tenant's row plans, newest first, and their total count."""
        c = s.row_plans.c
        with self.engine.connect() as conn:
            count = conn.execute(select(func.count()).select_from(s.row_plans).where(c.tenant == tenant)).scalar()
            rows = conn.execute(select(s.row_plans).where(c.tenant == tenant)
                                .order_by(c.created_at.desc(), c.id).limit(limit).offset(offset))
            return [RowPlanRecord(x.id, _aware(x.created_at), json.loads(x.result)) for x in rows], int(count or 0)

    # -- scans -------------------------------------------------------------------------------

    def add_scan(self, tenant: str, plant_id: str, *, camera: dict[str, Any], depth_scale: float,
                 fusion_config: dict[str, Any], label: str | None = None, keep: int | None = KEEP_SCANS) -> ScanRecord:
        """A new, empty scan of ``plant_id`` (the plant need not exist yet); only the plant's
        newest ``keep`` scans stay (None: all), the others go with their frames and blobs."""
        scan_id = "scan_" + secrets.token_hex(8)
        now = utcnow()
        c = s.scans.c
        freed = _Freed()
        with self._write() as conn, conn.begin():
            conn.execute(insert(s.scans).values(
                id=scan_id, tenant=tenant, plant_id=plant_id, created_at=now, label=label, camera=json.dumps(camera),
                depth_scale=float(depth_scale), fusion_config=json.dumps(fusion_config), frame_count=0))
            if keep is not None:
                kept = select(c.id).where(c.tenant == tenant, c.plant_id == plant_id).order_by(
                    c.created_at.desc(), c.id.desc()).limit(keep)
                doomed = [r[0] for r in conn.execute(select(c.id).where(
                    c.tenant == tenant, c.plant_id == plant_id, c.id.not_in([r[0] for r in conn.execute(kept)])))]
                self._delete_scans(conn, doomed, freed)
        self._drop_blobs(freed.keys)
        return ScanRecord(scan_id, plant_id, now, label, camera, float(depth_scale), fusion_config, 0, None, None)

    def _delete_scans(self, conn: Connection, scan_ids: list[str], freed: _Freed) -> None:
        if not scan_ids:
            return
        f, c = s.scan_frames.c, s.scans.c
        freed.keys.update(conn.execute(select(f.blob_key).where(f.scan_id.in_(scan_ids))).scalars())
        for row in conn.execute(select(c.points_key, c.mesh_key).where(c.id.in_(scan_ids))):
            freed.keys.update(row)
        conn.execute(delete(s.scan_frames).where(f.scan_id.in_(scan_ids)))
        conn.execute(delete(s.scans).where(c.id.in_(scan_ids)))

    def get_scan(self, tenant: str, plant_id: str, scan_id: str) -> ScanRecord:
        """A scan with its frames (``NotFound("scan")`` for another plant's or tenant's)."""
        with self.engine.connect() as conn:
            row = self._scan_row(conn, tenant, plant_id, scan_id)
            frames = self._frame_rows(conn, [scan_id])
        return _scan(row, frames.get(scan_id, ()))

    def list_scans(self, tenant: str, plant_id: str, *, limit: int, offset: int) -> tuple[list[ScanRecord], int]:
        """The plant's scans, newest first, and their total count (no plant row needed)."""
        c = s.scans.c
        where = (c.tenant == tenant, c.plant_id == plant_id)
        with self.engine.connect() as conn:
            count = conn.execute(select(func.count()).select_from(s.scans).where(*where)).scalar_one()
            rows = conn.execute(select(s.scans).where(*where).order_by(c.created_at.desc(), c.id.desc())
                                .limit(limit).offset(offset)).all()
            frames = self._frame_rows(conn, [r.id for r in rows])
        return [_scan(r, frames.get(r.id, ())) for r in rows], int(count)

    def _scan_row(self, conn: Connection, tenant: str, plant_id: str, scan_id: str, *, lock: bool = False) -> Any:
        c = s.scans.c
        query = select(s.scans).where(c.tenant == tenant, c.plant_id == plant_id, c.id == scan_id)
        row = conn.execute(query.with_for_update() if lock else query).first()
        if row is None:
            raise NotFound("scan", scan_id)
        return row

    def _frame_rows(self, conn: Connection, scan_ids: list[str]) -> dict[str, tuple[FrameRecord, ...]]:
        f = s.scan_frames.c
        out: dict[str, list[FrameRecord]] = {}
        if scan_ids:
            for r in conn.execute(select(f.scan_id, f.frame_index, f.created_at, f.meta)
                                  .where(f.scan_id.in_(scan_ids)).order_by(f.scan_id, f.frame_index)):
                out.setdefault(r.scan_id, []).append(FrameRecord(r.scan_id, r.frame_index, _aware(r.created_at),
                                                                 json.loads(r.meta)))
        return {k: tuple(v) for k, v in out.items()}

    def add_frames(self, tenant: str, plant_id: str, scan_id: str, frames: list[tuple[np.ndarray, dict[str, Any]]],
                   *, max_frames: int) -> list[FrameRecord]:
        """Append ``frames`` ``(depth (H, W) float32 metres, meta)`` to a scan, all or none.

        The scan and the frame limit are checked before the blobs are written (a refused request
        uploads nothing), then again in the transaction that numbers and inserts the frames.
        """
        from tpvp.limits import check_frame_count

        with self.engine.connect() as conn:
            check_frame_count(self._scan_row(conn, tenant, plant_id, scan_id).frame_count, len(frames), max_frames)
        ns = namespace(tenant, plant_id)
        blobs = []
        for depth, _ in frames:
            data = encode_frame_depth(depth)
            key = blob_key(ns, data)
            self.blobs.put(key, data)
            blobs.append((key, len(data)))
        now = utcnow()
        with self._write() as conn, conn.begin():
            row = self._scan_row(conn, tenant, plant_id, scan_id, lock=True)
            check_frame_count(row.frame_count, len(frames), max_frames)
            records = [FrameRecord(scan_id, row.frame_count + i, now, meta) for i, (_, meta) in enumerate(frames)]
            conn.execute(insert(s.scan_frames), [
                {"scan_id": scan_id, "frame_index": r.index, "tenant": tenant, "plant_id": plant_id, "created_at": now,
                 "meta": json.dumps(r.meta), "blob_key": key, "stored_bytes": size}
                for r, (key, size) in zip(records, blobs)])
            res = conn.execute(update(s.scans).where(s.scans.c.id == scan_id, s.scans.c.frame_count == row.frame_count)
                               .values(frame_count=row.frame_count + len(frames)))
            if res.rowcount != 1:
                raise StoreError(f"scan {scan_id!r} changed concurrently")
        return records

    def load_frames(self, tenant: str, plant_id: str, scan_id: str) -> tuple[ScanRecord, list[np.ndarray]]:
        """A scan and the ``(H, W)`` float32 depth of each of its frames, in order."""
        f = s.scan_frames.c
        with self.engine.connect() as conn:
            row = self._scan_row(conn, tenant, plant_id, scan_id)
            frames = self._frame_rows(conn, [scan_id]).get(scan_id, ())
            keys = conn.execute(select(f.blob_key).where(f.scan_id == scan_id).order_by(f.frame_index)).scalars().all()
        return _scan(row, frames), [decode_frame_depth(self.blobs.get(k)) for k in keys[:len(frames)]]

    def store_fusion(self, tenant: str, plant_id: str, scan_id: str, *, covered: int, summary: dict[str, Any],
                     points: np.ndarray, mesh: bytes) -> ScanRecord:
        """Keep a fusion of the scan's first ``covered`` frames: its points (a cloud blob), its mesh
        (binary PLY) and its ``summary``. A fusion of fewer frames than the stored one (a slower
        concurrent request) is not kept; the scan is returned as stored."""
        ns = namespace(tenant, plant_id)
        cloud = encode_points(points)
        points_key, mesh_key = blob_key(ns, cloud), blob_key(ns, mesh)
        self.blobs.put(points_key, cloud)
        self.blobs.put(mesh_key, mesh)
        c = s.scans.c
        freed = _Freed()
        with self._write() as conn, conn.begin():
            row = self._scan_row(conn, tenant, plant_id, scan_id, lock=True)
            if row.fused_frames is None or row.fused_frames <= covered:
                freed.keys.update({row.points_key, row.mesh_key} - {points_key, mesh_key})
                conn.execute(update(s.scans).where(c.id == scan_id).values(
                    fused_frames=covered, fusion=json.dumps(summary), points_key=points_key, mesh_key=mesh_key,
                    fused_bytes=len(cloud) + len(mesh)))
            else:
                freed.keys.update({points_key, mesh_key} - {row.points_key, row.mesh_key})
        self._drop_blobs(freed.keys)
        return self.get_scan(tenant, plant_id, scan_id)

    def load_scan_points(self, tenant: str, plant_id: str, scan_id: str, *, current: bool = True) -> tuple[ScanRecord, np.ndarray]:
        """A scan and its fused points (float64 (K, 3)); :class:`NotFused` before its first fusion,
        :class:`FusionStale` (with ``current``) when frames were added since."""
        record, key = self._fused(tenant, plant_id, scan_id, "points_key", current)
        return record, decode_points(self.blobs.get(key))

    def load_scan_mesh(self, tenant: str, plant_id: str, scan_id: str) -> tuple[ScanRecord, bytes]:
        """A scan and its fused mesh (binary PLY); the errors of :meth:`load_scan_points`."""
        record, key = self._fused(tenant, plant_id, scan_id, "mesh_key", True)
        return record, self.blobs.get(key)

    def _fused(self, tenant: str, plant_id: str, scan_id: str, column: str, current: bool) -> tuple[ScanRecord, str]:
        with self.engine.connect() as conn:
            row = self._scan_row(conn, tenant, plant_id, scan_id)
        record = _scan(row, ())
        route = f"POST /v1/plants/{plant_id}/scans/{scan_id}/fuse"
        if record.fused_frames is None:
            raise NotFused(f"scan {scan_id!r} has not been fused yet: {route}")
        if current and not record.fusion_current:
            raise FusionStale(f"scan {scan_id!r} has {record.frame_count} frames but its fusion covers "
                              f"{record.fused_frames}: fuse it again ({route})")
        return record, getattr(row, column)

    def _touch(self, conn: Connection, tenant: str, plant_id: str, **values: Any) -> None:
        res = conn.execute(update(s.plants).where(s.plants.c.tenant == tenant, s.plants.c.plant_id == plant_id)
                           .values(**values))
        if res.rowcount != 1:
            raise NotFound("plant", plant_id)

    def _prune(self, conn: Connection, table, tenant: str, plant_id: str, retention: Retention, *,
               freed: _Freed | None = None) -> None:
        """Keep the plant's newest registrations or plans within ``retention`` (blob keys to ``freed``)."""
        c = table.c
        keep = retention.registrations if table is s.registrations else retention.plans
        age = retention.registration_max_age_s if table is s.registrations else None
        if keep is None and age is None:
            return
        kept = (select(c.id).where(c.tenant == tenant, c.plant_id == plant_id)
                .order_by(c.created_at.desc(), c.id))
        if keep is not None:
            kept = kept.limit(keep)
        if age is not None:
            kept = kept.where(c.created_at >= utcnow() - timedelta(seconds=age))
        doomed = delete(table).where(c.tenant == tenant, c.plant_id == plant_id,
                                     c.id.not_in([r[0] for r in conn.execute(kept)]))
        if freed is not None:
            rows = conn.execute(doomed.returning(c.blob_key)).scalars().all()
            freed.keys.update(rows)
            freed.registrations += len(rows)
        else:
            conn.execute(doomed)

    # -- retention ---------------------------------------------------------------------------

    def set_retention(self, tenant: str, retention: Retention | None) -> None:
        """Give ``tenant`` its own retention, or (``None``) return it to the default."""
        t = s.tenant_retention
        with self._write() as conn, conn.begin():
            conn.execute(delete(t).where(t.c.tenant == tenant))
            if retention is not None:
                conn.execute(insert(t).values(tenant=tenant, updated_at=utcnow(), **dataclasses.asdict(retention)))

    def retention_for(self, tenant: str) -> tuple[Retention, bool]:
        """The retention of ``tenant``'s plants, and whether it is the tenant's own."""
        with self.engine.connect() as conn:
            return self._retention(conn, tenant), self._own_retention(conn, tenant) is not None

    def list_retention(self) -> dict[str, Retention]:
        """Every tenant that has its own retention."""
        t = s.tenant_retention
        with self.engine.connect() as conn:
            return {r.tenant: _retention_of(r) for r in conn.execute(select(t).order_by(t.c.tenant))}

    def _own_retention(self, conn: Connection, tenant: str) -> Retention | None:
        t = s.tenant_retention
        row = conn.execute(select(t).where(t.c.tenant == tenant)).first()
        return _retention_of(row) if row is not None else None

    def _retention(self, conn: Connection, tenant: str) -> Retention:
        return self._own_retention(conn, tenant) or self.retention

    # -- garbage collection ------------------------------------------------------------------

    def gc(self, *, grace_s: float = 3600.0, dry_run: bool = False) -> GcReport:
        """Apply the age retention to every plant, then delete the blobs no row refers to.

        Only blobs older than ``grace_s`` are deleted: a write in flight has stored its blob and
        not yet committed its row ("blob first, then metadata"), so a young blob may still become
        referenced. ``dry_run`` counts without deleting anything.
        """
        freed = _Freed()
        if not dry_run:
            for tenant, plant_id, latest in self._all_plants():
                with self._write() as conn, conn.begin():
                    retention = self._retention(conn, tenant)
                    self._prune_versions(conn, tenant, plant_id, latest, utcnow(), freed, retention)
                    self._prune(conn, s.registrations, tenant, plant_id, retention, freed=freed)
            self._drop_blobs(freed.keys)
        listed = list(self.blobs.list())
        with self.engine.connect() as conn:
            referenced = set()
            for table, column in s.BLOB_REFERENCES:
                referenced.update(k for k in conn.execute(select(table.c[column])).scalars() if k)
        cutoff = utcnow() - timedelta(seconds=grace_s)
        orphans = [b for b in listed if b.key not in referenced and _aware(b.modified) < cutoff]
        if not dry_run:
            for blob in orphans:
                self.blobs.delete(blob.key)
        return GcReport(len(listed), len(referenced), len(orphans), sum(b.size for b in orphans),
                        freed.versions, freed.registrations, dry_run)

    def _all_plants(self) -> list[tuple[str, str, int]]:
        p = s.plants.c
        with self.engine.connect() as conn:
            return [tuple(r) for r in conn.execute(select(p.tenant, p.plant_id, p.latest_version))]

    # -- idempotency -------------------------------------------------------------------------

    def get_idempotent(self, tenant: str, scope: str, key: str, *, ttl_s: int) -> IdempotentResult | None:
        c = s.idempotency.c
        with self.engine.connect() as conn:
            row = conn.execute(select(s.idempotency).where(c.tenant == tenant, c.scope == scope, c.key == key)).first()
        if row is None or _aware(row.created_at) < utcnow() - timedelta(seconds=ttl_s):
            return None
        return IdempotentResult(row.body_hash, row.status, json.loads(row.response))

    def put_idempotent(self, tenant: str, scope: str, key: str, body_hash: str, status: int,
                       response: dict[str, Any], *, ttl_s: int) -> IdempotentResult:
        """Store a result; when a concurrent request stored one first, returns that one instead."""
        c = s.idempotency.c
        try:
            with self._write() as conn, conn.begin():
                conn.execute(delete(s.idempotency).where(
                    c.tenant == tenant, c.scope == scope, c.key == key,
                    c.created_at < utcnow() - timedelta(seconds=ttl_s)))
                conn.execute(insert(s.idempotency).values(tenant=tenant, scope=scope, key=key, body_hash=body_hash,
                                                          status=status, response=json.dumps(response),
                                                          created_at=utcnow()))
        except IntegrityError:
            stored = self.get_idempotent(tenant, scope, key, ttl_s=ttl_s)
            if stored is not None:
                return stored
            raise
        return IdempotentResult(body_hash, status, response)


def _scan(row: Any, frames: tuple[FrameRecord, ...]) -> ScanRecord:
    return ScanRecord(row.id, row.plant_id, _aware(row.created_at), row.label, json.loads(row.camera),
                      float(row.depth_scale), json.loads(row.fusion_config), int(row.frame_count), row.fused_frames,
                      json.loads(row.fusion) if row.fusion is not None else None, tuple(frames))


def _retention_of(row: Any) -> Retention:
    return Retention(**{f.name: getattr(row, f.name) for f in dataclasses.fields(Retention)})


def _sqlite_events(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _connect(dbapi_conn, _record) -> None:  # noqa: ANN001 - DB-API types
        dbapi_conn.isolation_level = None  # SQLAlchemy emits BEGIN itself (below)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=30000")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin(conn: Connection) -> None:
        immediate = conn.get_execution_options().get("tpvp_immediate", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


