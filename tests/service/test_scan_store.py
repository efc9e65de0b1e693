"""The scans' storage on SQLite and PostgreSQL: the newest scans kept with their blobs, a frame
shared by two scans stored once and kept while either refers to it, ``tpvp gc`` never collecting a
blob a scan refers to, a slower fusion of fewer frames not replacing a newer one."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from service_testlib import fresh_database
from tpvp_service.storage import FileBlobStore, Store
from tpvp_service.storage.blobs import blob_key


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store(request, tmp_path):
    with fresh_database(request.param, tmp_path, "tpvp_scans") as url:
        st = Store(url, blobs=FileBlobStore(tmp_path / "blobs"))
        st.migrate()
        try:
            yield st
        finally:
            st.close()


def _keys(store) -> set[str]:
    return {b.key for b in store.blobs.list()}


def test_retention_keeps_the_newest_scans_and_gc_never_collects_a_scan_blob(store):
    shared = np.full((3, 4), 0.5, np.float32)  # the same frame in two scans: one blob
    scans = []
    for k in range(3):
        scan_ = store.add_scan("t", "p", camera={}, depth_scale=0.001, fusion_config={}, keep=2)
        store.add_frames("t", "p", scan_.id, [(shared, {}), (np.full((3, 4), 0.1 * (k + 1), np.float32), {})],
                         max_frames=10)
        store.store_fusion("t", "p", scan_.id, covered=2, summary={"k": k}, points=np.full((5, 3), k + 0.5),
                           mesh=f"ply {k}".encode())
        scans.append(scan_.id)
        if k == 1:
            before_pruning = _keys(store)
    kept, _ = store.list_scans("t", "p", limit=10, offset=0)
    assert [x.id for x in kept] == scans[:0:-1]  # the newest two, newest first
    first_only = before_pruning - _keys(store)
    assert len(first_only) == 3  # the first scan's own frame, points and mesh; the shared frame stays
    assert any(k.endswith(hashlib.sha256(b"ply 0").hexdigest()) for k in first_only)
    orphan = blob_key("0" * 32, b"orphan")
    store.blobs.put(orphan, b"orphan")
    report = store.gc(grace_s=0)
    assert report.deleted == 1 and orphan not in _keys(store)
    record, depths = store.load_frames("t", "p", scans[2])
    assert np.array_equal(depths[0], shared) and store.load_scan_points("t", "p", scans[2])[1][0, 0] == 2.5
    assert store.load_scan_mesh("t", "p", scans[2])[1] == b"ply 2"
    # a plant with scans and no prior (a first cycle) is deleted with them; its blobs go
    store.delete_plant("t", "p")
    assert store.list_scans("t", "p", limit=10, offset=0) == ([], 0) and _keys(store) == set()


def test_a_refused_fusion_of_fewer_frames_keeps_the_newer_one(store):
    scan_ = store.add_scan("t", "p", camera={}, depth_scale=0.001, fusion_config={})
    store.add_frames("t", "p", scan_.id, [(np.ones((2, 2), np.float32), {})] * 3, max_frames=10)
    store.store_fusion("t", "p", scan_.id, covered=3, summary={"n": 3}, points=np.ones((4, 3)), mesh=b"three")
    late = store.store_fusion("t", "p", scan_.id, covered=2, summary={"n": 2}, points=np.zeros((4, 3)), mesh=b"two")
    assert late.fusion == {"n": 3} and late.fusion_current
    assert store.load_scan_mesh("t", "p", scan_.id)[1] == b"three" and len(_keys(store)) == 3


def test_deleting_a_plant_deletes_its_scans_and_their_blobs(store):
    store.put_prior("t", "p", np.random.default_rng(0).random((20, 3)))
    scan_ = store.add_scan("t", "p", camera={}, depth_scale=0.001, fusion_config={})
    store.add_frames("t", "p", scan_.id, [(np.ones((2, 2), np.float32), {})], max_frames=10)
    other = store.add_scan("t", "q", camera={}, depth_scale=0.001, fusion_config={})
    store.add_frames("t", "q", other.id, [(np.ones((2, 2), np.float32), {})], max_frames=10)
    assert len(_keys(store)) == 3  # the prior, and one frame blob in each plant's namespace
    store.delete_plant("t", "p")
    assert store.list_scans("t", "p", limit=10, offset=0)[1] == 0 and store.list_scans("t", "q", limit=10, offset=0)[1] == 1
    assert len(_keys(store)) == 1 and store.load_frames("t", "q", other.id)[1][0].shape == (2, 2)
