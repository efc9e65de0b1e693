"""Plants and priors over real HTTP, on SQLite and PostgreSQL: formats, ETags, tenancy, errors."""

from __future__ import annotations

import io
import threading

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud, parse_cloud

from service_testlib import cloud

NPY = {"Content-Type": "application/x-npy"}


def npy(points: np.ndarray) -> bytes:
    return encode_cloud(points, "npy")


def test_healthz_needs_no_key(server):
    with server.client(None) as c:
        r = c.get("/healthz")
    assert r.status_code == 200 and r.json() == {"status": "ok"}


@pytest.mark.parametrize("key", [None, "tpvp_not-a-real-key"])
def test_v1_without_valid_key_is_401(server, key):
    with server.client(key) as c:
        r = c.get("/v1/plants")
    assert r.status_code == 401
    assert r.json()["code"] == "unauthorized"
    assert r.headers["www-authenticate"] == "Bearer"


def test_revoked_key_is_401(server):
    record, secret = server.store.create_key("greenhouse-a", "short-lived")
    with server.client(secret) as c:
        assert c.get("/v1/plants").status_code == 200
        assert server.store.revoke_key(record.id)
        r = c.get("/v1/plants")
    assert r.status_code == 401 and r.json()["code"] == "unauthorized"


def test_create_get_and_download_npy(server, plant_id):
    pts = cloud(300, seed=1)
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(pts), headers=NPY, params={"label": "cycle-1"})
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["version"] == 1 and body["point_count"] == 300 and body["label"] == "cycle-1"
        assert r.headers["etag"] == body["etag"]
        assert np.allclose(body["bbox"]["min"], pts.min(axis=0)) and np.allclose(body["bbox"]["max"], pts.max(axis=0))
        g = c.get(f"/v1/plants/{plant_id}")
        assert g.status_code == 200 and g.headers["etag"] == body["etag"]
        assert g.json()["latest_version"] == 1 and g.json()["prior"]["sha256"] == body["sha256"]
        d = c.get(body["cloud_url"], params={"format": "npy"})
    assert d.status_code == 200 and d.headers["content-type"] == "application/x-npy"
    assert np.array_equal(np.load(io.BytesIO(d.content)), pts)  # lossless


@pytest.mark.parametrize("fmt,binary", [("ply", True), ("ply", False), ("pcd", True), ("pcd", False)])
def test_upload_ply_and_pcd(server, plant_id, fmt, binary):
    pts = cloud(200, seed=2)
    data = encode_cloud(pts, fmt, binary=binary)
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=data, headers={"Content-Type": f"application/x-{fmt}"})
        assert r.status_code == 201, r.text
        d = c.get(f"/v1/plants/{plant_id}/prior/versions/1/cloud", params={"format": fmt, "binary": binary})
    assert d.status_code == 200
    assert np.allclose(parse_cloud(d.content, fmt), parse_cloud(data, fmt), atol=1e-6)
    assert r.json()["point_count"] == 200


def test_upload_json_and_download_json(server, plant_id):
    pts = cloud(50, seed=3)
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", json={"points": pts.tolist(), "label": "2026-05-01"})
        assert r.status_code == 201, r.text
        d = c.get(f"/v1/plants/{plant_id}/prior/versions/1/cloud", params={"format": "json"})
    assert r.json()["label"] == "2026-05-01"
    assert d.json()["count"] == 50 and np.allclose(d.json()["points"], pts)


def test_replace_needs_if_match(server, plant_id):
    with server.client() as c:
        first = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 1)), headers=NPY)
        etag = first.headers["etag"]
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 2)), headers=NPY)
        assert r.status_code == 428 and r.json()["code"] == "precondition_required"
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 2)), headers={**NPY, "If-Match": '"v9-0000"'})
        assert r.status_code == 412 and r.json()["code"] == "precondition_failed"
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 2)), headers={**NPY, "If-None-Match": "*"})
        assert r.status_code == 412
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 2)), headers={**NPY, "If-Match": etag})
        assert r.status_code == 200 and r.json()["version"] == 2 and r.headers["etag"] != etag
        # the old ETag is now stale
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 3)), headers={**NPY, "If-Match": etag})
        assert r.status_code == 412
        versions = c.get(f"/v1/plants/{plant_id}/prior/versions").json()
        v1 = c.get(f"/v1/plants/{plant_id}/prior/versions/1")
        missing = c.get(f"/v1/plants/{plant_id}/prior/versions/9")
    assert versions["count"] == 2 and [v["version"] for v in versions["data"]] == [1, 2]
    assert v1.status_code == 200 and v1.headers["etag"] == etag == v1.json()["etag"]
    assert missing.status_code == 404 and missing.json()["code"] == "prior_version_not_found"


def test_if_none_match_star_creates_only(server, plant_id):
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(10)), headers={**NPY, "If-None-Match": "*"})
        assert r.status_code == 201
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(10)), headers={**NPY, "If-None-Match": "*"})
    assert r.status_code == 412 and r.json()["code"] == "precondition_failed"


def test_if_match_on_missing_plant_is_412(server, plant_id):
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(10)), headers={**NPY, "If-Match": '"v1-abc"'})
    assert r.status_code == 412


def test_conditional_get_304(server, plant_id):
    with server.client() as c:
        etag = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(10)), headers=NPY).headers["etag"]
        r = c.get(f"/v1/plants/{plant_id}/prior", headers={"If-None-Match": etag})
    assert r.status_code == 304 and r.headers["etag"] == etag


def test_etag_race_one_writer_wins_none_lost(server, plant_id):
    with server.client() as c:
        etag = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100, 0)), headers=NPY).headers["etag"]
    writers = 4
    barrier = threading.Barrier(writers)
    results: dict[int, tuple[int, dict]] = {}

    def write(i: int) -> None:
        with server.client() as c:
            body = npy(cloud(100, 10 + i))
            barrier.wait()
            r = c.put(f"/v1/plants/{plant_id}/prior", content=body, headers={**NPY, "If-Match": etag})
            results[i] = (r.status_code, r.json())

    threads = [threading.Thread(target=write, args=(i,)) for i in range(writers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    statuses = sorted(s for s, _ in results.values())
    assert statuses == [200] + [412] * (writers - 1), results
    winner = next(i for i, (s, _) in results.items() if s == 200)
    with server.client() as c:
        versions = c.get(f"/v1/plants/{plant_id}/prior/versions").json()
        latest = c.get(f"/v1/plants/{plant_id}/prior/versions/2/cloud").content
    assert versions["count"] == 2
    assert np.array_equal(np.load(io.BytesIO(latest)), cloud(100, 10 + winner))  # the winner's write is kept


def test_tenant_isolation(server, plant_id):
    with server.client("a") as a, server.client("b") as b:
        assert a.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(10)), headers=NPY).status_code == 201
        r = b.get(f"/v1/plants/{plant_id}")
        assert r.status_code == 404 and r.json()["code"] == "plant_not_found"
        assert b.get(f"/v1/plants/{plant_id}/prior/versions/1/cloud").status_code == 404
        assert b.delete(f"/v1/plants/{plant_id}").status_code == 404
        assert plant_id not in [p["plant_id"] for p in b.get("/v1/plants", params={"limit": 200}).json()["data"]]
        # the same id in tenant b is a different plant
        assert b.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(20)), headers=NPY).status_code == 201
        assert a.get(f"/v1/plants/{plant_id}").json()["prior"]["point_count"] == 10
        assert b.get(f"/v1/plants/{plant_id}").json()["prior"]["point_count"] == 20


def test_list_plants_paginated(server):
    key_record, secret = server.store.create_key("greenhouse-pages")
    ids = [f"p{i:02d}" for i in range(5)]
    with server.client(secret) as c:
        for pid in ids:
            assert c.put(f"/v1/plants/{pid}/prior", content=npy(cloud(5)), headers=NPY).status_code == 201
        page1 = c.get("/v1/plants", params={"limit": 2, "offset": 0}).json()
        page3 = c.get("/v1/plants", params={"limit": 2, "offset": 4}).json()
        bad = c.get("/v1/plants", params={"limit": 0})
    assert page1["count"] == 5 and [p["plant_id"] for p in page1["data"]] == ids[:2]
    assert [p["plant_id"] for p in page3["data"]] == ids[4:]
    assert bad.status_code == 422 and bad.json()["code"] == "validation_error"


def test_delete_plant(server, plant_id):
    with server.client() as c:
        etag = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(10)), headers=NPY).headers["etag"]
        assert c.delete(f"/v1/plants/{plant_id}", headers={"If-Match": '"v7-00"'}).status_code == 412
        assert c.delete(f"/v1/plants/{plant_id}", headers={"If-Match": etag}).status_code == 204
        assert c.get(f"/v1/plants/{plant_id}").status_code == 404
        assert c.get(f"/v1/plants/{plant_id}/prior/versions").status_code == 404
        assert c.delete(f"/v1/plants/{plant_id}").status_code == 404


@pytest.mark.parametrize("bad_id, detail", [
    ("-leading-dash", "should match pattern"),
    ("has space", "should match pattern"),
    ("x" * 65, "at most 64 characters"),
    ("semi;colon", "should match pattern"),
])
def test_plant_id_charset(server, bad_id, detail):
    with server.client() as c:
        r = c.put(f"/v1/plants/{bad_id}/prior", content=npy(cloud(10)), headers=NPY)
    assert r.status_code == 422 and r.json()["code"] == "validation_error"
    assert r.json()["message"].startswith("path.plant_id: ") and detail in r.json()["message"]


def test_plant_id_with_an_encoded_slash_is_another_path(server):
    # the server decodes %2F, so "dot..%2F" splits the path: no route matches (not a bad id)
    with server.client() as c:
        r = c.put("/v1/plants/dot..%2F/prior", content=npy(cloud(10)), headers=NPY)
    assert r.status_code == 404 and r.json()["code"] == "not_found"


def test_nan_and_inf_rejected(server, plant_id):
    pts = cloud(10)
    pts[3, 1] = np.nan
    with server.client() as c:
        raw = io.BytesIO()
        np.save(raw, pts)  # encode_cloud refuses NaN itself
        r = c.put(f"/v1/plants/{plant_id}/prior", content=raw.getvalue(), headers=NPY)
        assert r.status_code == 422 and r.json()["code"] == "invalid_cloud"
        assert "NaN" in r.json()["message"]
        r = c.put(f"/v1/plants/{plant_id}/prior", content=b'{"points": [[0, 0, Infinity]]}',
                  headers={"Content-Type": "application/json"})
        assert r.status_code == 422
        assert c.get(f"/v1/plants/{plant_id}").status_code == 404  # nothing half-written


def test_millimetres_rejected_with_hint(server, plant_id):
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(100) * 1000.0), headers=NPY)
    assert r.status_code == 422
    assert r.json()["code"] == "implausible_extent" and "millimetres" in r.json()["message"]


def test_bad_bodies(server, plant_id):
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=b"hello", headers={"Content-Type": "text/plain"})
        assert r.status_code == 415 and r.json()["code"] == "unsupported_media_type"
        r = c.put(f"/v1/plants/{plant_id}/prior", content=b"ply\nnot really", headers={"Content-Type": "application/x-ply"})
        assert r.status_code == 422 and r.json()["code"] == "invalid_cloud"
        r = c.put(f"/v1/plants/{plant_id}/prior", json={"points": [[1, 2]]})
        assert r.status_code == 422 and r.json()["code"] == "validation_error"
        r = c.get(f"/v1/plants/{plant_id}/prior/versions/1/cloud", params={"format": "obj"})
        assert r.status_code == 422


def test_unknown_route_is_json_404(server):
    with server.client() as c:
        r = c.get("/v1/nothing-here")
    assert r.status_code == 404 and r.json()["code"] == "not_found"
