"""The store on SQLite and PostgreSQL: versioned schema, atomic writes, pruning, key hashing."""

from __future__ import annotations


import numpy as np
import pytest
from sqlalchemy import insert, text

from service.storage import NotFound, PreconditionFailed, Store, StoreError
from service.storage import schema as s
from service.storage import store as store_module

from service_testlib import cloud, fresh_database


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store(request, tmp_path):
    with fresh_database(request.param, tmp_path, "tpvp_store") as url:
        st = Store(url)
        st.migrate()
        try:
            yield st
        finally:
            st.close()


def test_schema_is_versioned_and_migrate_is_idempotent(store):
    assert store.schema_version() == s.SCHEMA_VERSION
    assert store.migrate() == s.SCHEMA_VERSION
    with store.engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM tpvp_schema")).scalar() == 1


def test_newer_schema_is_refused(store):
    with store.engine.begin() as conn:
        conn.execute(insert(s.schema_version).values(version=s.SCHEMA_VERSION + 1, applied_at=store_module.utcnow()))
    with pytest.raises(StoreError, match="newer"):
        store.migrate()


def test_crash_mid_write_leaves_no_half_version(store, monkeypatch):
    pts = cloud(50)
    real_insert = store_module.insert

    def failing_insert(table):
        if table is s.prior_versions:
            raise RuntimeError("simulated crash while writing the cloud")
        return real_insert(table)

    monkeypatch.setattr(store_module, "insert", failing_insert)
    with pytest.raises(RuntimeError):
        store.put_prior("t", "p", pts)
    monkeypatch.setattr(store_module, "insert", real_insert)
    with pytest.raises(NotFound):
        store.get_plant("t", "p")  # the plant row was rolled back with the version
    v1, _ = store.put_prior("t", "p", pts)
    monkeypatch.setattr(store_module, "insert", failing_insert)
    with pytest.raises(RuntimeError):
        store.put_prior("t", "p", pts * 0.5, if_match=v1.etag)
    monkeypatch.setattr(store_module, "insert", real_insert)
    plant = store.get_plant("t", "p")
    assert plant.latest_version == 1 and plant.prior.etag == v1.etag  # the bump was rolled back


def test_points_roundtrip_and_hash(store):
    pts = cloud(1000, seed=7)
    v, created = store.put_prior("t", "p", pts, label="c3")
    rec, back = store.load_prior("t", "p")
    assert created and np.array_equal(back, pts) and back.dtype == np.float64
    assert rec.sha256 == store_module.points_sha256(pts) and rec.label == "c3"
    assert rec.bbox_min == tuple(pts.min(axis=0)) and rec.point_count == 1000


def test_stale_etag_and_concurrent_create(store):
    v1, _ = store.put_prior("t", "p", cloud(10))
    v2, _ = store.put_prior("t", "p", cloud(10, 1), if_match=v1.etag)
    with pytest.raises(PreconditionFailed):
        store.put_prior("t", "p", cloud(10, 2), if_match=v1.etag)
    assert store.put_prior("t", "p", cloud(10, 3), if_match=f'"x", {v2.etag}')[0].version == 3  # an If-Match list


def test_registrations_and_plans_are_pruned(store, monkeypatch):
    monkeypatch.setattr(store_module, "KEEP_LATEST", 3)
    store.put_prior("t", "p", cloud(10))
    arr = cloud(5)
    regs = [store.add_registration("t", "p", 1, {"x": i}, observation=arr, warped=arr, approximation=arr).id
            for i in range(5)]
    plans = [store.add_plan("t", "p", {"i": i}).id for i in range(5)]
    assert {r.id for r in store.list_registrations("t", "p")} == set(regs[-3:])
    assert {p.id for p in store.list_plans("t", "p")} == set(plans[-3:])
    assert store.get_plant("t", "p").latest_plan_id == plans[-1]


def test_keys_store_only_hashes(store):
    record, secret = store.create_key("gh", "n")
    with store.engine.connect() as conn:
        stored = [tuple(r) for r in conn.execute(text("SELECT * FROM api_keys"))]
    assert secret not in repr(stored) and store_module.hash_key(secret) in repr(stored)
    assert store.tenant_of(secret) == "gh" and store.tenant_of(secret + "x") is None
    assert store.revoke_key(record.id) and store.tenant_of(secret) is None
