"""The store: one small interface over SQLAlchemy 2 (SQLite embedded default, or PostgreSQL).

Every write is one transaction, so a crash never leaves a half-written prior version, and an
ETag-conditional replace is a compare-and-set on the plant's ``latest_version``: of two writers
holding the same ETag exactly one wins, the other gets :class:`PreconditionFailed`.
"""

from __future__ import annotations

import hashlib
import io
import json
import secrets
import zlib
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Connection, create_engine, delete, event, func, insert, select, text, update
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError

from . import schema as s

#: Registrations and plans kept per plant (older ones are pruned on insert).
KEEP_LATEST = 20


class StoreError(Exception):
    """Base of the store's failures."""


class NotFound(StoreError):
    def __init__(self, what: str, ident: str) -> None:
        super().__init__(f"{what.replace('_', ' ')} {ident!r} not found")
        self.what = what


class PreconditionFailed(StoreError):
    """If-Match does not name the current version, or If-None-Match: * and the plant exists."""


class PreconditionRequired(StoreError):
    """Replacing an existing prior needs If-Match."""


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def _aware(t: datetime) -> datetime:
    return t if t.tzinfo is not None else t.replace(tzinfo=timezone.utc)


# ------------------------------------------------------------------------------------------
# Point-cloud blobs


def points_sha256(points: np.ndarray) -> str:
    """SHA-256 of ``points`` as little-endian float64 (N, 3) in C order."""
    return hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).hexdigest()


def pack_points(points: np.ndarray) -> bytes:
    """Compressed, lossless blob of a float64 (N, 3) array."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(points, dtype="<f8"), allow_pickle=False)
    return zlib.compress(buf.getvalue(), 6)


def unpack_points(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(zlib.decompress(blob)), allow_pickle=False)


def hash_key(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def etag_of(version: int, sha256: str) -> str:
    return f'"v{version}-{sha256[:16]}"'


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

    @property
    def etag(self) -> str:
        return etag_of(self.version, self.sha256)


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
class IdempotentResult:
    body_hash: str
    status: int
    response: dict[str, Any]


def _version(row: Any) -> PriorVersionRecord:
    return PriorVersionRecord(
        plant_id=row.plant_id, version=row.version, created_at=_aware(row.created_at), label=row.label,
        point_count=int(row.point_count), bbox_min=(row.min_x, row.min_y, row.min_z),
        bbox_max=(row.max_x, row.max_y, row.max_z), sha256=row.sha256)


_VERSION_COLUMNS = [c for c in s.prior_versions.c if c.name != "cloud"]


class Store:
    """The service's persistence; thread-safe (one SQLAlchemy engine, a connection per call)."""

    def __init__(self, url: str, *, echo: bool = False) -> None:
        self.url = url
        self.is_sqlite = url.startswith("sqlite")
        if self.is_sqlite:
            path = url.split("///", 1)[-1]
            if path and path != ":memory:":
                Path(path).parent.mkdir(parents=True, exist_ok=True)
            self.engine: Engine = create_engine(url, echo=echo, connect_args={"check_same_thread": False, "timeout": 30})
            _sqlite_events(self.engine)
        else:
            self.engine = create_engine(url, echo=echo, pool_pre_ping=True, pool_size=10, max_overflow=20)

    # -- connections -------------------------------------------------------------------------

    def _write(self):
        """A write transaction (``BEGIN IMMEDIATE`` on SQLite, so writers queue instead of failing)."""
        return self.engine.connect().execution_options(tpvp_immediate=True)

    def close(self) -> None:
        self.engine.dispose()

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
                for statement in s.MIGRATIONS.get(version, ()):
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
        q = select(s.api_keys.c.tenant).where(s.api_keys.c.key_hash == hash_key(secret), s.api_keys.c.revoked_at.is_(None))
        with self.engine.connect() as conn:
            return conn.execute(q).scalar()

    # -- plants and priors -------------------------------------------------------------------

    def put_prior(self, tenant: str, plant_id: str, points: np.ndarray, *, label: str | None = None,
                  if_match: str | None = None, if_none_match: str | None = None) -> tuple[PriorVersionRecord, bool]:
        """Append a prior version; returns it and whether the plant was created.

        Raises :class:`PreconditionFailed` on a stale ``if_match`` (or ``if_none_match="*"`` when
        the plant exists) and :class:`PreconditionRequired` when replacing without ``if_match``.
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        sha = points_sha256(points)
        now = utcnow()
        lo, hi = points.min(axis=0), points.max(axis=0)
        blob = pack_points(points)
        p = s.plants.c
        try:
            with self._write() as conn, conn.begin():
                row = conn.execute(select(s.plants).where(p.tenant == tenant, p.plant_id == plant_id)
                                   .with_for_update()).first()
                if row is None:
                    if if_match is not None:
                        raise PreconditionFailed(f"plant {plant_id!r} does not exist (If-Match given)")
                    version, created = 1, True
                    conn.execute(insert(s.plants).values(tenant=tenant, plant_id=plant_id, created_at=now,
                                                         updated_at=now, latest_version=1))
                else:
                    current = self._version_row(conn, tenant, plant_id, row.latest_version)
                    if if_none_match is not None and if_none_match.strip() == "*":
                        raise PreconditionFailed(f"plant {plant_id!r} already exists (If-None-Match: *)")
                    if if_match is None:
                        raise PreconditionRequired(f"plant {plant_id!r} exists: send If-Match with its ETag to replace the prior")
                    if not _etag_matches(if_match, etag_of(current.version, current.sha256)):
                        raise PreconditionFailed(f"If-Match does not match the current version {current.version} of {plant_id!r}")
                    version, created = row.latest_version + 1, False
                    res = conn.execute(update(s.plants).where(p.tenant == tenant, p.plant_id == plant_id,
                                                              p.latest_version == row.latest_version)
                                       .values(latest_version=version, updated_at=now))
                    if res.rowcount != 1:
                        raise PreconditionFailed(f"plant {plant_id!r} changed concurrently")
                conn.execute(insert(s.prior_versions).values(
                    tenant=tenant, plant_id=plant_id, version=version, created_at=now, label=label,
                    point_count=len(points), min_x=float(lo[0]), min_y=float(lo[1]), min_z=float(lo[2]),
                    max_x=float(hi[0]), max_y=float(hi[1]), max_z=float(hi[2]), sha256=sha, cloud=blob))
        except IntegrityError as exc:  # a concurrent writer created the plant or the version first
            raise PreconditionFailed(f"plant {plant_id!r} changed concurrently") from exc
        return PriorVersionRecord(plant_id, version, now, label, len(points), tuple(map(float, lo)),
                                  tuple(map(float, hi)), sha), created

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
            blob = conn.execute(select(v.cloud).where(v.tenant == tenant, v.plant_id == plant_id,
                                                      v.version == record.version)).scalar()
        if blob is None:
            raise NotFound("prior_version", f"{plant_id}/{record.version}")
        return record, unpack_points(blob)

    def delete_plant(self, tenant: str, plant_id: str, *, if_match: str | None = None) -> None:
        """Delete a plant with its history, registrations and plans."""
        with self._write() as conn, conn.begin():
            row = conn.execute(select(s.plants).where(s.plants.c.tenant == tenant, s.plants.c.plant_id == plant_id)
                               .with_for_update()).first()
            if row is None:
                raise NotFound("plant", plant_id)
            if if_match is not None:
                current = self._version_row(conn, tenant, plant_id, row.latest_version)
                if not _etag_matches(if_match, current.etag):
                    raise PreconditionFailed(f"If-Match does not match the current version {current.version} of {plant_id!r}")
            for table in (s.plans, s.registrations, s.prior_versions, s.plants):
                conn.execute(delete(table).where(table.c.tenant == tenant, table.c.plant_id == plant_id))

    # -- registrations -----------------------------------------------------------------------

    def add_registration(self, tenant: str, plant_id: str, prior_version: int, result: dict[str, Any], *,
                         observation: np.ndarray, warped: np.ndarray, approximation: np.ndarray) -> RegistrationRecord:
        reg_id = "reg_" + secrets.token_hex(8)
        now = utcnow()
        result = dict(result, id=reg_id, plant_id=plant_id, prior_version=prior_version, created_at=now.isoformat())
        with self._write() as conn, conn.begin():
            self._touch(conn, tenant, plant_id, latest_registration_id=reg_id)
            conn.execute(insert(s.registrations).values(
                id=reg_id, tenant=tenant, plant_id=plant_id, prior_version=prior_version, created_at=now,
                result=json.dumps(result), observation=pack_points(observation), warped=pack_points(warped),
                approximation=pack_points(approximation)))
            self._prune(conn, s.registrations, tenant, plant_id)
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
            row = conn.execute(select(r.observation, r.warped, r.approximation).where(r.id == reg_id)).first()
        return record, {"observation": unpack_points(row.observation), "warped": unpack_points(row.warped),
                        "approximation": unpack_points(row.approximation)}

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
            self._prune(conn, s.plans, tenant, plant_id)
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

    def _touch(self, conn: Connection, tenant: str, plant_id: str, **values: Any) -> None:
        res = conn.execute(update(s.plants).where(s.plants.c.tenant == tenant, s.plants.c.plant_id == plant_id)
                           .values(**values))
        if res.rowcount != 1:
            raise NotFound("plant", plant_id)

    def _prune(self, conn: Connection, table, tenant: str, plant_id: str) -> None:
        keep = (select(table.c.id).where(table.c.tenant == tenant, table.c.plant_id == plant_id)
                .order_by(table.c.created_at.desc(), table.c.id).limit(KEEP_LATEST))
        keep_ids = [r[0] for r in conn.execute(keep)]
        conn.execute(delete(table).where(table.c.tenant == tenant, table.c.plant_id == plant_id,
                                         table.c.id.not_in(keep_ids)))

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


def _etag_matches(header: str, etag: str) -> bool:
    """RFC 9110 strong comparison of an If-Match list against ``etag`` (``*`` matches any)."""
    for tag in (t.strip() for t in header.split(",")):
        if tag == "*" or tag == etag:
            return True
    return False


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


