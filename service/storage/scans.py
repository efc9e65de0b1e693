"""Scans: one cycle's depth frames of a plant, and their fusion (points and mesh).

A scan belongs to ``(tenant, plant_id)`` without needing the plant's row (a first cycle has no
prior yet). Frames are only ever appended; a fusion covers the first ``fused_frames`` of them and
is current while no frame came after it.
"""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import Connection, delete, func, insert, select, update

from . import schema as s
from .codec import decode_frame_depth, decode_points, encode_frame_depth, encode_points, namespace
from .errors import FusionStale, NotFound, NotFused, StoreError
from .references import Freed, drop_unreferenced
from .retention import newest_ids
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend

#: Scans kept per plant by default (older ones are pruned when a scan is created).
KEEP_SCANS = 20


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


# -- scans -----------------------------------------------------------------------------------


def add_scan(db: Backend, tenant: str, plant_id: str, *, camera: dict[str, Any], depth_scale: float,
             fusion_config: dict[str, Any], label: str | None = None, keep: int | None = KEEP_SCANS) -> ScanRecord:
    """A new, empty scan of ``plant_id`` (the plant need not exist yet); only the plant's
    newest ``keep`` scans stay (None: all), the others go with their frames and blobs."""
    scan_id = "scan_" + secrets.token_hex(8)
    now = utcnow()
    c = s.scans.c
    where = s.of_plant(s.scans, tenant, plant_id)
    freed = Freed()
    with db.transaction() as conn:
        conn.execute(insert(s.scans).values(
            id=scan_id, tenant=tenant, plant_id=plant_id, created_at=now, label=label, camera=json.dumps(camera),
            depth_scale=float(depth_scale), fusion_config=json.dumps(fusion_config), frame_count=0))
        if keep is not None:
            kept = newest_ids(conn, s.scans, where, keep=keep, order=(c.created_at.desc(), c.id.desc()))
            doomed = conn.execute(select(c.id).where(*where, c.id.not_in(kept))).scalars().all()
            _delete_scans(conn, doomed, freed)
    drop_unreferenced(db, freed.keys)
    return ScanRecord(scan_id, plant_id, now, label, camera, float(depth_scale), fusion_config, 0, None, None)


def _delete_scans(conn: Connection, scan_ids: list[str], freed: Freed) -> None:
    if not scan_ids:
        return
    f, c = s.scan_frames.c, s.scans.c
    freed.keys.update(conn.execute(select(f.blob_key).where(f.scan_id.in_(scan_ids))).scalars())
    for row in conn.execute(select(c.points_key, c.mesh_key).where(c.id.in_(scan_ids))):
        freed.keys.update(row)
    conn.execute(delete(s.scan_frames).where(f.scan_id.in_(scan_ids)))
    conn.execute(delete(s.scans).where(c.id.in_(scan_ids)))


def get_scan(db: Backend, tenant: str, plant_id: str, scan_id: str) -> ScanRecord:
    """A scan with its frames (``NotFound("scan")`` for another plant's or tenant's)."""
    with db.read() as conn:
        row = _scan_row(conn, tenant, plant_id, scan_id)
        frames = _frame_rows(conn, [scan_id])
    return _scan(row, frames.get(scan_id, ()))


def list_scans(db: Backend, tenant: str, plant_id: str, *, limit: int, offset: int) -> tuple[list[ScanRecord], int]:
    """The plant's scans, newest first, and their total count (no plant row needed)."""
    c = s.scans.c
    where = s.of_plant(s.scans, tenant, plant_id)
    with db.read() as conn:
        count = conn.execute(select(func.count()).select_from(s.scans).where(*where)).scalar_one()
        rows = conn.execute(select(s.scans).where(*where).order_by(c.created_at.desc(), c.id.desc())
                            .limit(limit).offset(offset)).all()
        frames = _frame_rows(conn, [r.id for r in rows])
    return [_scan(r, frames.get(r.id, ())) for r in rows], int(count)


# -- frames ----------------------------------------------------------------------------------


def add_frames(db: Backend, tenant: str, plant_id: str, scan_id: str, frames: list[tuple[np.ndarray, dict[str, Any]]],
               *, max_frames: int) -> list[FrameRecord]:
    """Append ``frames`` ``(depth (H, W) float32 metres, meta)`` to a scan, all or none.

    The scan and the frame limit are checked before the blobs are written (a refused request
    uploads nothing), then again in the transaction that numbers and inserts the frames.
    """
    from tpvp.limits import check_frame_count

    with db.read() as conn:
        check_frame_count(_scan_row(conn, tenant, plant_id, scan_id).frame_count, len(frames), max_frames)
    ns = namespace(tenant, plant_id)
    blobs = []
    for depth, _ in frames:
        data = encode_frame_depth(depth)
        blobs.append((db.put_blob(ns, data), len(data)))
    now = utcnow()
    with db.transaction() as conn:
        row = _scan_row(conn, tenant, plant_id, scan_id, lock=True)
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


def load_frames(db: Backend, tenant: str, plant_id: str, scan_id: str) -> tuple[ScanRecord, list[np.ndarray]]:
    """A scan and the ``(H, W)`` float32 depth of each of its frames, in order."""
    f = s.scan_frames.c
    with db.read() as conn:
        row = _scan_row(conn, tenant, plant_id, scan_id)
        frames = _frame_rows(conn, [scan_id]).get(scan_id, ())
        keys = conn.execute(select(f.blob_key).where(f.scan_id == scan_id).order_by(f.frame_index)).scalars().all()
    return _scan(row, frames), [decode_frame_depth(db.blobs.get(k)) for k in keys[:len(frames)]]


# -- fusion ----------------------------------------------------------------------------------


def store_fusion(db: Backend, tenant: str, plant_id: str, scan_id: str, *, covered: int, summary: dict[str, Any],
                 points: np.ndarray, mesh: bytes) -> ScanRecord:
    """Keep a fusion of the scan's first ``covered`` frames: its points (a cloud blob), its mesh
    (binary PLY) and its ``summary``. A fusion of fewer frames than the stored one (a slower
    concurrent request) is not kept; the scan is returned as stored."""
    ns = namespace(tenant, plant_id)
    cloud = encode_points(points)
    points_key, mesh_key = db.put_blob(ns, cloud), db.put_blob(ns, mesh)
    freed = Freed()
    with db.transaction() as conn:
        row = _scan_row(conn, tenant, plant_id, scan_id, lock=True)
        if row.fused_frames is None or row.fused_frames <= covered:
            freed.keys.update({row.points_key, row.mesh_key} - {points_key, mesh_key})
            conn.execute(update(s.scans).where(s.scans.c.id == scan_id).values(
                fused_frames=covered, fusion=json.dumps(summary), points_key=points_key, mesh_key=mesh_key,
                fused_bytes=len(cloud) + len(mesh)))
        else:
            freed.keys.update({points_key, mesh_key} - {row.points_key, row.mesh_key})
    drop_unreferenced(db, freed.keys)
    return get_scan(db, tenant, plant_id, scan_id)


def load_scan_points(db: Backend, tenant: str, plant_id: str, scan_id: str, *,
                     current: bool = True) -> tuple[ScanRecord, np.ndarray]:
    """A scan and its fused points (float64 (K, 3)); :class:`NotFused` before its first fusion,
    :class:`FusionStale` (with ``current``) when frames were added since."""
    record, key = _fused(db, tenant, plant_id, scan_id, "points_key", current)
    return record, decode_points(db.blobs.get(key))


def load_scan_mesh(db: Backend, tenant: str, plant_id: str, scan_id: str) -> tuple[ScanRecord, bytes]:
    """A scan and its fused mesh (binary PLY); the errors of :meth:`load_scan_points`."""
    record, key = _fused(db, tenant, plant_id, scan_id, "mesh_key", True)
    return record, db.blobs.get(key)


def _fused(db: Backend, tenant: str, plant_id: str, scan_id: str, column: str, current: bool) -> tuple[ScanRecord, str]:
    with db.read() as conn:
        row = _scan_row(conn, tenant, plant_id, scan_id)
    record = _scan(row, ())
    route = f"POST /v1/plants/{plant_id}/scans/{scan_id}/fuse"
    if record.fused_frames is None:
        raise NotFused(f"scan {scan_id!r} has not been fused yet: {route}")
    if current and not record.fusion_current:
        raise FusionStale(f"scan {scan_id!r} has {record.frame_count} frames but its fusion covers "
                          f"{record.fused_frames}: fuse it again ({route})")
    return record, getattr(row, column)


# -- rows ------------------------------------------------------------------------------------


def _scan_row(conn: Connection, tenant: str, plant_id: str, scan_id: str, *, lock: bool = False) -> Any:
    query = select(s.scans).where(*s.of_plant(s.scans, tenant, plant_id), s.scans.c.id == scan_id)
    row = conn.execute(query.with_for_update() if lock else query).first()
    if row is None:
        raise NotFound("scan", scan_id)
    return row


def _frame_rows(conn: Connection, scan_ids: list[str]) -> dict[str, tuple[FrameRecord, ...]]:
    f = s.scan_frames.c
    out: dict[str, list[FrameRecord]] = {}
    if scan_ids:
        for r in conn.execute(select(f.scan_id, f.frame_index, f.created_at, f.meta)
                              .where(f.scan_id.in_(scan_ids)).order_by(f.scan_id, f.frame_index)):
            out.setdefault(r.scan_id, []).append(FrameRecord(r.scan_id, r.frame_index, aware(r.created_at),
                                                             json.loads(r.meta)))
    return {k: tuple(v) for k, v in out.items()}


def _scan(row: Any, frames: tuple[FrameRecord, ...]) -> ScanRecord:
    return ScanRecord(row.id, row.plant_id, aware(row.created_at), row.label, json.loads(row.camera),
                      float(row.depth_scale), json.loads(row.fusion_config), int(row.frame_count), row.fused_frames,
                      json.loads(row.fusion) if row.fusion is not None else None, tuple(frames))
