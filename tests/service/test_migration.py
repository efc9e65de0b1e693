"""Schema version 1 (clouds inside the database) migrates to version 2 (clouds in the blob store)
without loss, every cloud verified by its SHA-256; a damaged version-1 cloud stops the migration
with nothing changed. Version 2 migrates to version 3 (the row plans' table) and version 3 to
version 4 (the scans' tables), their data kept."""

from __future__ import annotations

import io
import json
import zlib

import numpy as np
import pytest
from sqlalchemy import (BigInteger, Column, DateTime, Float, Integer, LargeBinary, MetaData, String, Table, Text,
                        create_engine, insert, inspect, select)

from tpvp_service.storage import Store, StoreError
from tpvp_service.storage import schema as s
from tpvp_service.storage.codec import points_sha256
from tpvp_service.storage.timestamps import utcnow

from service_testlib import cloud, fresh_database

v1 = MetaData()
Table("tpvp_schema", v1, Column("version", Integer, primary_key=True), Column("applied_at", DateTime(timezone=True)))
Table("plants", v1, Column("tenant", String(64), primary_key=True), Column("plant_id", String(64), primary_key=True),
      Column("created_at", DateTime(timezone=True)), Column("updated_at", DateTime(timezone=True)),
      Column("latest_version", Integer), Column("latest_registration_id", String(40)),
      Column("latest_plan_id", String(40)))
Table("prior_versions", v1, Column("tenant", String(64), primary_key=True), Column("plant_id", String(64), primary_key=True),
      Column("version", Integer, primary_key=True), Column("created_at", DateTime(timezone=True)),
      Column("label", String(128)), Column("point_count", BigInteger),
      *[Column(f"{e}_{a}", Float) for e in ("min", "max") for a in "xyz"],
      Column("sha256", String(64)), Column("cloud", LargeBinary, nullable=False))
Table("registrations", v1, Column("id", String(40), primary_key=True), Column("tenant", String(64)),
      Column("plant_id", String(64)), Column("prior_version", Integer), Column("created_at", DateTime(timezone=True)),
      Column("result", Text), Column("observation", LargeBinary, nullable=False),
      Column("warped", LargeBinary, nullable=False), Column("approximation", LargeBinary, nullable=False))


def v1_blob(points: np.ndarray) -> bytes:
    """A cloud as schema version 1 stored it: zlib (level 6) of a float64 ``.npy``."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(points, dtype="<f8"))
    return zlib.compress(buf.getvalue(), 6)


def make_v1_store(url: str, *, damage: bool = False) -> dict:
    """A version-1 database with two versions of one plant and one registration; returns the clouds."""
    now = utcnow()
    priors = {1: cloud(300, seed=1), 2: cloud(400, seed=2)}
    obs, warped, extra = cloud(100, seed=3), cloud(400, seed=4), cloud(30, seed=5)
    approx = np.vstack([warped, obs, extra])
    engine = create_engine(url)
    with engine.begin() as conn:
        v1.create_all(conn)
        conn.execute(insert(v1.tables["tpvp_schema"]).values(version=1, applied_at=now))
        conn.execute(insert(v1.tables["plants"]).values(tenant="t", plant_id="p", created_at=now, updated_at=now,
                                                         latest_version=2, latest_registration_id="reg_1"))
        for version, pts in priors.items():
            stored = pts * 2 if damage and version == 2 else pts  # a damaged row: its bytes no longer match
            conn.execute(insert(v1.tables["prior_versions"]).values(
                tenant="t", plant_id="p", version=version, created_at=now, label=f"c{version}", point_count=len(pts),
                **{f"{e}_{a}": float(f(pts[:, i])) for e, f in (("min", np.min), ("max", np.max))
                   for i, a in enumerate("xyz")}, sha256=points_sha256(pts), cloud=v1_blob(stored)))
        conn.execute(insert(v1.tables["registrations"]).values(
            id="reg_1", tenant="t", plant_id="p", prior_version=2, created_at=now, result=json.dumps({"id": "reg_1"}),
            observation=v1_blob(obs), warped=v1_blob(warped), approximation=v1_blob(approx)))
    engine.dispose()
    return {"priors": priors, "observation": obs, "warped": warped, "approximation": approx}


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def v1_url(request, tmp_path):
    with fresh_database(request.param, tmp_path, "tpvp_migrate") as url:
        yield url, request.param


def _blobs(backend, request, tmp_path):
    if backend == "postgres":
        return request.getfixturevalue("s3").blob_store()
    from tpvp_service.storage import FileBlobStore
    return FileBlobStore(tmp_path / "blobs")


def test_version_1_clouds_move_to_the_blob_store_without_loss(v1_url, request, tmp_path):
    url, backend = v1_url
    clouds = make_v1_store(url)
    store = Store(url, blobs=_blobs(backend, request, tmp_path))
    try:
        assert store.migrate() == s.SCHEMA_VERSION == 4
        assert store.migrated["prior_versions"] == 2 and store.migrated["registrations"] == 1
        for version, pts in clouds["priors"].items():
            record, back = store.load_prior("t", "p", version)
            assert np.array_equal(back, pts) and record.sha256 == points_sha256(pts) and record.label == f"c{version}"
        _, arrays = store.load_registration("t", "p", "reg_1")
        for name in ("observation", "warped", "approximation"):
            assert np.array_equal(arrays[name], clouds[name]), name
        columns = {c["name"] for c in inspect(store.engine).get_columns("prior_versions")}
        assert "cloud" not in columns and "blob_key" in columns
        assert len(list(store.blobs.list())) == 3
        assert store.migrate() == s.SCHEMA_VERSION  # a second run has nothing to do
        assert {"row_plans", "scans", "scan_frames"} <= set(inspect(store.engine).get_table_names())
        # new writes work on the migrated tables
        store.put_prior("t", "p", cloud(10, seed=9), if_match=store.get_plant("t", "p").prior.etag)
    finally:
        store.close()


def test_a_damaged_version_1_cloud_stops_the_migration_with_nothing_changed(v1_url, request, tmp_path):
    url, backend = v1_url
    make_v1_store(url, damage=True)
    store = Store(url, blobs=_blobs(backend, request, tmp_path))
    try:
        with pytest.raises(StoreError, match="version 2 does not match its SHA-256"):
            store.migrate()
        assert store.schema_version() == 1
        with store.engine.connect() as conn:
            assert len(conn.execute(select(v1.tables["prior_versions"].c.cloud)).all()) == 2  # still in the database
    finally:
        store.close()


def test_a_version_2_store_gains_the_row_plans_table_and_keeps_its_data(v1_url, request, tmp_path):
    url, backend = v1_url
    store = Store(url, blobs=_blobs(backend, request, tmp_path))
    try:
        store.migrate()
        points = cloud(50, seed=3)
        store.put_prior("t", "p", points)
        with store.engine.begin() as conn:  # back to what a version-2 service left
            s.row_plans.drop(conn)
            conn.execute(s.schema_version.update().values(version=2))
        assert store.schema_version() == 2
        assert "row_plans" not in inspect(store.engine).get_table_names()
        assert store.migrate() == s.SCHEMA_VERSION
        assert store.schema_version() == s.SCHEMA_VERSION
        assert np.array_equal(store.load_prior("t", "p")[1], points)
        plan = store.add_row_plan("t", {"plants": []})
        assert store.get_row_plan("t", plan.id).result["id"] == plan.id
    finally:
        store.close()


def test_a_version_3_store_gains_the_scan_tables_and_keeps_its_data(v1_url, request, tmp_path):
    url, backend = v1_url
    store = Store(url, blobs=_blobs(backend, request, tmp_path))
    try:
        store.migrate()
        points = cloud(50, seed=4)
        store.put_prior("t", "p", points)
        row_plan = store.add_row_plan("t", {"plants": []})
        with store.engine.begin() as conn:  # back to what a version-3 service left
            s.scan_frames.drop(conn)
            s.scans.drop(conn)
            conn.execute(s.schema_version.update().values(version=3))
        assert store.schema_version() == 3
        assert not {"scans", "scan_frames"} & set(inspect(store.engine).get_table_names())
        assert store.migrate() == 4 and store.schema_version() == 4
        assert np.array_equal(store.load_prior("t", "p")[1], points)
        assert store.get_row_plan("t", row_plan.id).result["id"] == row_plan.id
        scan = store.add_scan("t", "p", camera={"width": 4}, depth_scale=0.001, fusion_config={})
        depth = np.ones((3, 4), dtype=np.float32)
        store.add_frames("t", "p", scan.id, [(depth, {"view_id": None})], max_frames=10)
        record, depths = store.load_frames("t", "p", scan.id)
        assert record.frame_count == 1 and np.array_equal(depths[0], depth)
    finally:
        store.close()
