"""Registrations: a scan registered to a plant's prior, its result and its three clouds as one blob.

The clouds (warped prior, observation, approximation P~+) are ranges of one array (see
:func:`.codec.registration_cloud`); the row keeps where each lies (``layout``).
"""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import func, insert, select

from . import schema as s
from .codec import decode_points, encode_points, namespace, registration_cloud, split_registration, storage_dtype
from .errors import NotFound
from .priors import get_plant, touch_plant
from .references import Freed, drop_unreferenced
from .retention import prune_registrations, tenant_retention
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend


@dataclass(frozen=True)
class RegistrationRecord:
    id: str
    plant_id: str
    prior_version: int
    created_at: datetime
    result: dict[str, Any]


_r = s.registrations.c
_RECORD_COLUMNS = (_r.id, _r.plant_id, _r.prior_version, _r.created_at, _r.result)


def add_registration(db: Backend, tenant: str, plant_id: str, prior_version: int, result: dict[str, Any], *,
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
    key = db.put_blob(namespace(tenant, plant_id), data)
    freed = Freed()
    with db.transaction() as conn:
        touch_plant(conn, tenant, plant_id, latest_registration_id=reg_id)
        conn.execute(insert(s.registrations).values(
            id=reg_id, tenant=tenant, plant_id=plant_id, prior_version=prior_version, created_at=now,
            result=json.dumps(result), blob_key=key, layout=json.dumps(layout), stored_bytes=len(data)))
        prune_registrations(conn, tenant, plant_id, tenant_retention(db, conn, tenant), freed)
    drop_unreferenced(db, freed.keys)
    return RegistrationRecord(reg_id, plant_id, prior_version, now, result)


def get_registration(db: Backend, tenant: str, plant_id: str, reg_id: str) -> RegistrationRecord:
    with db.read() as conn:
        row = conn.execute(select(*_RECORD_COLUMNS).where(*s.of_plant(s.registrations, tenant, plant_id),
                                                          _r.id == reg_id)).first()
    if row is None:
        raise NotFound("registration", reg_id)
    return _registration(row)


def load_registration(db: Backend, tenant: str, plant_id: str,
                      reg_id: str) -> tuple[RegistrationRecord, dict[str, np.ndarray]]:
    """The record and its arrays ``observation``, ``warped``, ``approximation`` (float64 (N, 3))."""
    record = get_registration(db, tenant, plant_id, reg_id)
    with db.read() as conn:
        row = conn.execute(select(_r.blob_key, _r.layout).where(_r.id == reg_id)).first()
    if row is None:
        raise NotFound("registration", reg_id)
    return record, split_registration(decode_points(db.blobs.get(row.blob_key)), json.loads(row.layout))


def list_registrations(db: Backend, tenant: str, plant_id: str, *, limit: int | None = None,
                       offset: int = 0) -> tuple[list[RegistrationRecord], int]:
    """The plant's registrations, newest first, from ``offset`` on (at most ``limit``), and how many
    it has."""
    get_plant(db, tenant, plant_id)
    where = s.of_plant(s.registrations, tenant, plant_id)
    with db.read() as conn:
        count = conn.execute(select(func.count()).select_from(s.registrations).where(*where)).scalar_one()
        rows = conn.execute(select(*_RECORD_COLUMNS).where(*where).order_by(_r.created_at.desc(), _r.id)
                            .limit(limit).offset(offset))
        return [_registration(x) for x in rows], count


def _registration(row: Any) -> RegistrationRecord:
    return RegistrationRecord(row.id, row.plant_id, row.prior_version, aware(row.created_at), json.loads(row.result))
