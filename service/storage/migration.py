"""Bringing a store to :data:`schema.SCHEMA_VERSION`, and the data step of version 2.

:func:`migrate` creates a new store's tables or runs, in one transaction, the steps of
:data:`schema.MIGRATIONS` from the store's version up. Version 2 has a data step: clouds leave
the database for the blob store.

Version 1 kept every cloud as a zlib-compressed float64 ``.npy`` in the row (``prior_versions.cloud``
and a registration's ``observation``, ``warped`` and ``approximation``). Each one is decoded, its
SHA-256 checked against the row's (priors) or recorded (registrations), written to the blob store
in the current format, read back and checked again; only then does the row get its blob key. It
runs inside the migration's transaction: when anything fails nothing is committed, the old
columns stay, and a rerun starts over (blobs written before the failure are reused or collected by
``tpvp gc``).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from sqlalchemy import Connection, func, insert, select, text

from . import schema as s
from .blobs import BlobStore, blob_key
from .codec import (PRIOR_LEVEL, REGISTRATION_LEVEL, decode_points, encode_points, namespace, points_sha256,
                    registration_cloud, split_registration)
from .errors import StoreError
from .timestamps import utcnow

if TYPE_CHECKING:
    from .backend import Backend

#: The PostgreSQL advisory lock that lets one of several replicas starting at once migrate.
_MIGRATION_LOCK = 7273770501


def migrate(db: Backend) -> int:
    """Create or migrate the schema to :data:`schema.SCHEMA_VERSION`; returns that version."""
    with db.transaction() as conn:
        if not db.is_sqlite:  # several replicas may start at once
            conn.execute(text(f"SELECT pg_advisory_xact_lock({_MIGRATION_LOCK})"))
        s.metadata.create_all(conn, checkfirst=True)
        current = conn.execute(select(func.max(s.schema_version.c.version))).scalar()
        if current is None:
            conn.execute(insert(s.schema_version).values(version=s.SCHEMA_VERSION, applied_at=utcnow()))
            return s.SCHEMA_VERSION
        if current > s.SCHEMA_VERSION:
            raise StoreError(f"store schema version {current} is newer than this service ({s.SCHEMA_VERSION})")
        for version in range(current + 1, s.SCHEMA_VERSION + 1):
            _step(db, conn, version)
    return s.SCHEMA_VERSION


def _step(db: Backend, conn: Connection, version: int) -> None:
    """The statements (and for version 2 the data step) from ``version - 1`` to ``version``."""
    before, after = s.MIGRATIONS.get(version, ((), ()))
    for statement in before:
        conn.execute(text(statement))
    if version == 2:
        db.migrated = move_clouds_to_blobs(conn, db.blobs)
    for statement in after:
        conn.execute(text(statement))
    conn.execute(insert(s.schema_version).values(version=version, applied_at=utcnow()))


def schema_version(db: Backend) -> int | None:
    """The store's schema version (None before the first :func:`migrate`)."""
    with db.read() as conn:
        return conn.execute(select(func.max(s.schema_version.c.version))).scalar()


def move_clouds_to_blobs(conn: Connection, blobs: BlobStore) -> dict[str, int]:
    """Move every version-1 cloud of the database behind ``conn`` to ``blobs``; returns the counts."""
    moved = {"prior_versions": 0, "registrations": 0, "bytes": 0}
    versions = conn.execute(text("SELECT tenant, plant_id, version, sha256 FROM prior_versions")).all()
    for tenant, plant_id, version, sha in versions:
        blob = conn.execute(text(f"SELECT {s.V1_PRIOR_CLOUD} FROM prior_versions WHERE tenant = :t AND "
                                 "plant_id = :p AND version = :v"), {"t": tenant, "p": plant_id, "v": version}).scalar()
        what = f"prior {tenant}/{plant_id} version {version}"
        points = decode_points(blob)
        if points_sha256(points) != sha:
            raise StoreError(f"migration: {what} does not match its SHA-256 in the database; nothing migrated")
        key, size = _put_checked(blobs, namespace(tenant, plant_id), points, what, level=PRIOR_LEVEL)
        conn.execute(text("UPDATE prior_versions SET blob_key = :k, stored_bytes = :n WHERE tenant = :t AND "
                          "plant_id = :p AND version = :v"),
                     {"k": key, "n": size, "t": tenant, "p": plant_id, "v": version})
        moved["prior_versions"] += 1
        moved["bytes"] += size
    columns = ", ".join(s.V1_REGISTRATION_CLOUDS)
    for reg_id, tenant, plant_id in conn.execute(text("SELECT id, tenant, plant_id FROM registrations")).all():
        row = conn.execute(text(f"SELECT {columns} FROM registrations WHERE id = :i"), {"i": reg_id}).one()
        clouds = {name: decode_points(blob) for name, blob in zip(s.V1_REGISTRATION_CLOUDS, row)}
        cloud, layout = registration_cloud(clouds["observation"], clouds["warped"], clouds["approximation"])
        what = f"registration {tenant}/{plant_id}/{reg_id}"
        key, size = _put_checked(blobs, namespace(tenant, plant_id), cloud, what, level=REGISTRATION_LEVEL)
        back = split_registration(decode_points(blobs.get(key)), layout)
        for name, points in clouds.items():
            if points_sha256(back[name]) != points_sha256(points):
                raise StoreError(f"migration: {what}: the stored {name} differs from the database's; nothing migrated")
        conn.execute(text("UPDATE registrations SET blob_key = :k, layout = :l, stored_bytes = :n WHERE id = :i"),
                     {"k": key, "l": json.dumps(layout), "n": size, "i": reg_id})
        moved["registrations"] += 1
        moved["bytes"] += size
    return moved


def _put_checked(blobs: BlobStore, ns: str, points, what: str, *, level: int) -> tuple[str, int]:
    """Write ``points`` as a blob, read it back (the hash check of :meth:`BlobStore.get`) and
    compare the points; returns the key and the stored size."""
    data = encode_points(points, level=level)
    key = blob_key(ns, data)
    blobs.put(key, data)
    if points_sha256(decode_points(blobs.get(key))) != points_sha256(points):
        raise StoreError(f"migration: {what} reads back different points from the blob store; nothing migrated")
    return key, len(data)
