"""The store on SQLite + filesystem blobs and PostgreSQL + S3 (SeaweedFS): versioned schema,
atomic writes, pruning, key hashing."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy import insert, text

from tpvp_service.storage import BlobCorrupt, NotFound, PreconditionFailed, Retention, Store, StoreError
from tpvp_service.storage import priors
from tpvp_service.storage import schema as s
from tpvp_service.storage.blobs import blob_key
from tpvp_service.storage.codec import decode_points, points_sha256
from tpvp_service.storage.keys import hash_key
from tpvp_service.storage.timestamps import utcnow

from service_testlib import cloud, fresh_database


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store(request, tmp_path):
    with fresh_database(request.param, tmp_path, "tpvp_store") as url:
        # SQLite keeps its blobs next to the database file; PostgreSQL's go to the S3 server.
        st = Store(url, blobs=request.getfixturevalue("s3").blob_store() if request.param == "postgres" else None)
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
        conn.execute(insert(s.schema_version).values(version=s.SCHEMA_VERSION + 1, applied_at=utcnow()))
    with pytest.raises(StoreError, match="newer"):
        store.migrate()


def test_crash_mid_write_leaves_no_half_version(store, monkeypatch):
    pts = cloud(50)
    real_insert = priors.insert

    def failing_insert(table):
        if table is s.prior_versions:
            raise RuntimeError("simulated crash while writing the cloud")
        return real_insert(table)

    monkeypatch.setattr(priors, "insert", failing_insert)
    with pytest.raises(RuntimeError):
        store.put_prior("t", "p", pts)
    monkeypatch.setattr(priors, "insert", real_insert)
    with pytest.raises(NotFound):
        store.get_plant("t", "p")  # the plant row was rolled back with the version
    v1, _ = store.put_prior("t", "p", pts)
    monkeypatch.setattr(priors, "insert", failing_insert)
    with pytest.raises(RuntimeError):
        store.put_prior("t", "p", pts * 0.5, if_match=v1.etag)
    monkeypatch.setattr(priors, "insert", real_insert)
    plant = store.get_plant("t", "p")
    assert plant.latest_version == 1 and plant.prior.etag == v1.etag  # the bump was rolled back


def test_points_roundtrip_and_hash(store):
    pts = cloud(1000, seed=7)
    v, created = store.put_prior("t", "p", pts, label="c3")
    rec, back = store.load_prior("t", "p")
    assert created and np.array_equal(back, pts) and back.dtype == np.float64
    assert rec.sha256 == points_sha256(pts) and rec.label == "c3"
    assert rec.bbox_min == tuple(pts.min(axis=0)) and rec.point_count == 1000


def test_stale_etag_and_concurrent_create(store):
    v1, _ = store.put_prior("t", "p", cloud(10))
    v2, _ = store.put_prior("t", "p", cloud(10, 1), if_match=v1.etag)
    with pytest.raises(PreconditionFailed):
        store.put_prior("t", "p", cloud(10, 2), if_match=v1.etag)
    assert store.put_prior("t", "p", cloud(10, 3), if_match=f'"x", {v2.etag}')[0].version == 3  # an If-Match list


def test_registrations_and_plans_are_paged_newest_first(store):
    store.put_prior("t", "p", cloud(10))
    arr = cloud(5)
    regs = [store.add_registration("t", "p", 1, {"x": i}, observation=arr, warped=arr, approximation=arr).id
            for i in range(4)]
    plans = [store.add_plan("t", "p", {"i": i}).id for i in range(4)]
    page, count = store.list_registrations("t", "p", limit=2, offset=1)
    assert ([r.id for r in page], count) == ([regs[2], regs[1]], 4)
    page, count = store.list_plans("t", "p", limit=2, offset=3)
    assert ([p.id for p in page], count) == ([plans[0]], 4)


def test_registrations_and_plans_are_pruned(store):
    store.retention = Retention(registrations=3, plans=3)
    store.put_prior("t", "p", cloud(10))
    arr = cloud(5)
    regs = [store.add_registration("t", "p", 1, {"x": i}, observation=arr, warped=arr, approximation=arr).id
            for i in range(5)]
    plans = [store.add_plan("t", "p", {"i": i}).id for i in range(5)]
    assert {r.id for r in store.list_registrations("t", "p")[0]} == set(regs[-3:])
    assert {p.id for p in store.list_plans("t", "p")[0]} == set(plans[-3:])
    assert store.get_plant("t", "p").latest_plan_id == plans[-1]


def test_keys_store_only_hashes(store):
    record, secret = store.create_key("gh", "n")
    with store.engine.connect() as conn:
        stored = [tuple(r) for r in conn.execute(text("SELECT * FROM api_keys"))]
    assert secret not in repr(stored) and hash_key(secret) in repr(stored)
    assert store.tenant_of(secret) == "gh" and store.tenant_of(secret + "x") is None
    assert store.revoke_key(record.id) and store.tenant_of(secret) is None


def _blob_keys(store) -> set[str]:
    return {b.key for b in store.blobs.list()}


def test_float32_upload_is_stored_as_float32_and_read_back_exactly(store):
    pts32 = cloud(2000, seed=3).astype(np.float32)
    v32, _ = store.put_prior("t", "p32", pts32)
    v64, _ = store.put_prior("t", "p64", cloud(2000, seed=3))
    _, back = store.load_prior("t", "p32")
    assert back.dtype == np.float64 and np.array_equal(back, pts32.astype(np.float64))
    assert v32.sha256 == points_sha256(pts32.astype(np.float64))
    # zlib on random mantissas barely compresses: float32 halves the bytes of the float64 cloud
    assert 0.45 < v32.stored_bytes / v64.stored_bytes < 0.55


def test_registration_is_one_blob_without_copies(store):
    store.put_prior("t", "p", cloud(10))
    obs, warped, extra = cloud(300, seed=1), cloud(400, seed=2), cloud(50, seed=3)
    approx = np.vstack([warped, obs, extra])  # the inflation's layout
    before = _blob_keys(store)
    reg = store.add_registration("t", "p", 1, {}, observation=obs, warped=warped, approximation=approx)
    (key,) = _blob_keys(store) - before
    assert len(decode_points(store.blobs.get(key))) == 750  # the approximation alone
    _, arrays = store.load_registration("t", "p", reg.id)
    for name, expected in (("observation", obs), ("warped", warped), ("approximation", approx)):
        assert np.array_equal(arrays[name], expected), name
    _, arrays = store.load_registration("t", "p", store.add_registration(
        "t", "p", 1, {}, observation=obs, warped=warped, approximation=warped).id)  # inflation off
    assert np.array_equal(arrays["approximation"], warped) and np.array_equal(arrays["observation"], obs)


def test_a_float32_scan_gives_a_float32_registration(store):
    store.put_prior("t", "p", cloud(10))
    obs32 = cloud(300, seed=1).astype(np.float32).astype(np.float64)
    warped = cloud(400, seed=2)
    for name, obs in (("f32", obs32), ("f64", cloud(300, seed=1))):
        reg = store.add_registration("t", "p", 1, {}, observation=obs, warped=warped, approximation=np.vstack([warped, obs]))
        _, arrays = store.load_registration("t", "p", reg.id)
        assert np.array_equal(arrays["observation"], obs), name  # the observation is exact either way
        if name == "f32":
            assert np.array_equal(arrays["warped"], warped.astype(np.float32).astype(np.float64))
            assert np.abs(arrays["warped"] - warped).max() < 1e-8  # float32 rounding at plant scale
        else:
            assert np.array_equal(arrays["warped"], warped)
    with store.engine.connect() as conn:
        stored = [r[0] for r in conn.execute(text("SELECT stored_bytes FROM registrations ORDER BY created_at"))]
    assert 0.45 < stored[0] / stored[1] < 0.55


def test_deleting_a_plant_deletes_its_blobs_only(store):
    store.put_prior("t", "keep", cloud(20, seed=9))
    kept = _blob_keys(store)
    v1, _ = store.put_prior("t", "gone", cloud(20, seed=1))
    store.put_prior("t", "gone", cloud(20, seed=1), if_match=v1.etag)  # the same cloud again: one blob
    store.add_registration("t", "gone", 1, {}, observation=cloud(5), warped=cloud(6), approximation=cloud(6))
    assert len(_blob_keys(store) - kept) == 2
    store.delete_plant("t", "gone")
    assert _blob_keys(store) == kept
    assert np.array_equal(store.load_prior("t", "keep")[1], cloud(20, seed=9))


def test_prior_retention_by_count_and_age_keeps_the_latest(store):
    store.retention = Retention(prior_versions=2)
    etag = None
    for i in range(4):
        etag = store.put_prior("t", "p", cloud(10, seed=i), if_match=etag)[0].etag
    assert [v.version for v in store.list_versions("t", "p", limit=10, offset=0)[0]] == [3, 4]
    assert len(_blob_keys(store)) == 2
    with store.engine.begin() as conn:  # age every version by two days
        conn.execute(s.prior_versions.update().values(created_at=utcnow() - timedelta(days=2)))
    store.retention = Retention(prior_max_age_s=86400)
    report = store.gc(grace_s=0)
    assert report.pruned_versions == 1 and report.deleted == 0
    assert [v.version for v in store.list_versions("t", "p", limit=10, offset=0)[0]] == [4]
    assert np.array_equal(store.load_prior("t", "p")[1], cloud(10, seed=3)) and len(_blob_keys(store)) == 1


def test_gc_deletes_only_old_unreferenced_blobs(store):
    store.put_prior("t", "p", cloud(10))
    referenced = _blob_keys(store)
    orphan = blob_key("ab" * 16, b"left by a crash before the metadata commit")
    store.blobs.put(orphan, b"left by a crash before the metadata commit")
    young = store.gc(grace_s=3600)
    assert young.deleted == 0 and orphan in _blob_keys(store)  # a write in flight may still commit it
    dry = store.gc(grace_s=0, dry_run=True)
    assert dry.deleted == 1 and orphan in _blob_keys(store)
    report = store.gc(grace_s=0)
    assert (report.blobs, report.referenced, report.deleted) == (2, 1, 1)
    assert _blob_keys(store) == referenced


def test_a_corrupt_blob_is_never_served(store):
    store.put_prior("t", "p", cloud(100))
    (key,) = _blob_keys(store)
    data = bytearray(store.blobs.get(key))
    data[len(data) // 2] ^= 0xFF
    _overwrite(store.blobs, key, bytes(data))
    with pytest.raises(BlobCorrupt, match=key):
        store.load_prior("t", "p")


def _overwrite(blobs, key: str, data: bytes) -> None:
    """Replace a blob's bytes behind the store's back (bit rot, a bad copy)."""
    if hasattr(blobs, "root"):
        (blobs.root / key).write_bytes(data)
    else:
        blobs._client.put_object(Bucket=blobs.bucket, Key=blobs.prefix + key, Body=data)


def test_a_tenant_may_have_its_own_retention(store):
    store.set_retention("strict", Retention(prior_versions=1, registrations=1))
    for tenant in ("strict", "default"):
        etag = None
        for i in range(3):
            etag = store.put_prior(tenant, "p", cloud(10, seed=i), if_match=etag)[0].etag
            store.add_registration(tenant, "p", i + 1, {}, observation=cloud(5), warped=cloud(6), approximation=cloud(6))
    assert store.list_versions("strict", "p", limit=10, offset=0)[1] == 1
    assert store.list_registrations("strict", "p")[1] == 1
    assert store.list_versions("default", "p", limit=10, offset=0)[1] == 3  # the default keeps every version
    assert store.list_registrations("default", "p")[1] == 3
    assert store.retention_for("strict") == (Retention(prior_versions=1, registrations=1), True)
    store.set_retention("strict", None)
    assert store.retention_for("strict") == (store.retention, False)
