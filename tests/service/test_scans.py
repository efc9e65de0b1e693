"""Scans over HTTP: a cycle's depth frames in (JSON, binary PNG / NPY, batches), one fused model
out (points, mesh), the scan as the observation of register / nbv / plan and as the next prior,
every bad frame refused with its code and nothing stored; on SQLite and PostgreSQL."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest

from scan_testlib import CAMERA, frame_body, frames, look_away, npy, png, render, ring, scene_points
from service_testlib import ready

NPY = {"Content-Type": "application/x-npy"}
SPACE = {"preset": "hemisphere", "n": 16, "center": [0.0, 0.0, 0.07], "radius": 0.32}


def scan(c, plant_id: str, **body) -> dict:
    r = c.post(f"/v1/plants/{plant_id}/scans", json={"camera": CAMERA, **body})
    assert r.status_code == 201, r.text
    return r.json()


def add_batch(c, plant_id: str, scan_id: str, items: list[dict]) -> dict:
    r = c.post(f"/v1/plants/{plant_id}/scans/{scan_id}/frames/batch",
               json={"frames": [frame_body(f["depth"], f["position"], f["orientation"], view_id=f["view_id"])
                                for f in items]})
    assert r.status_code == 201, r.text
    return r.json()


def frame_count(c, plant_id: str, scan_id: str) -> int:
    return c.get(f"/v1/plants/{plant_id}/scans/{scan_id}").json()["frame_count"]


def query(position, orientation) -> dict:
    return {"position": ",".join(map(repr, position)), "orientation": ",".join(map(repr, orientation))}


# -- frames in ------------------------------------------------------------------------------


def test_frames_one_by_one_as_json_and_binary_and_in_a_batch(server, plant_id):
    info = {"width": 160, "height": 120, "K": [150.0, 0, 79.5, 0, 150.0, 59.5, 0, 0, 1], "D": [],
            "distortion_model": "plumb_bob", "min_range": 0.1, "max_range": 1.0}
    items = frames(6)
    with server.client() as c:
        s = c.post(f"/v1/plants/{plant_id}/scans", json={"camera": info, "label": "cycle 1"}).json()
        assert s["camera"] == {**CAMERA, "distortion": [0.0] * 5} and s["frame_count"] == 0 and s["fusion"] is None
        base = f"/v1/plants/{plant_id}/scans/{s['id']}/frames"
        f0, f1, f2, f3 = items[:4]
        got = [c.post(base, json=frame_body(f0["depth"], f0["position"], f0["orientation"], view_id="v0")),
               c.post(base, json=frame_body(f1["depth"], f1["position"], f1["orientation"], encoding="png")),
               c.post(base, content=png(f2["depth"]), headers={"Content-Type": "image/png"},
                      params={**query(f2["position"], f2["orientation"]), "view_id": "v2"}),
               # a 16-bit image in tenths of a millimetre, with its own depth scale
               c.post(base, content=npy(np.rint(f3["depth"] / 1e-4).astype(np.uint16)), headers=NPY,
                      params={**query(f3["position"], f3["orientation"]), "depth_scale": 1e-4})]
        assert [r.status_code for r in got] == [201] * 4, [r.text for r in got]
        batch = add_batch(c, plant_id, s["id"], items[4:])
        stored = c.get(f"/v1/plants/{plant_id}/scans/{s['id']}").json()
        listed = c.get(f"/v1/plants/{plant_id}/scans").json()
    assert [r.json()["index"] for r in got] == [0, 1, 2, 3] and [f["index"] for f in batch["data"]] == [4, 5]
    assert batch["count"] == 2
    assert stored["frame_count"] == 6 and [f["view_id"] for f in stored["frames"]] == ["v0", None, "v2", None, "v4", "v5"]
    for f, item in zip(stored["frames"], items):
        assert f["width"] == 160 and f["height"] == 120
        assert f["valid_pixels"] == int((item["depth"] > 0).sum())  # every rendered depth is within range
        assert np.allclose(f["pose"]["position"], item["position"])
        q = np.asarray(item["orientation"]) * np.sign(item["orientation"][3])  # stored with w >= 0
        assert np.allclose(f["pose"]["orientation"], q / np.linalg.norm(q))
    assert listed["count"] == 1 and listed["data"][0]["id"] == s["id"] and listed["data"][0]["label"] == "cycle 1"


def test_scans_are_listed_newest_first_and_a_frame_retry_is_replayed(server, plant_id):
    item = frames(1)[0]
    with server.client() as c:
        first, second = scan(c, plant_id), scan(c, plant_id)
        body = frame_body(item["depth"], item["position"], item["orientation"])
        key = {"Idempotency-Key": f"frame-{plant_id}"}
        a = c.post(f"/v1/plants/{plant_id}/scans/{first['id']}/frames", json=body, headers=key)
        b = c.post(f"/v1/plants/{plant_id}/scans/{first['id']}/frames", json=body, headers=key)
        listed = c.get(f"/v1/plants/{plant_id}/scans", params={"limit": 1}).json()
        count = frame_count(c, plant_id, first["id"])
    assert a.status_code == b.status_code == 201 and b.headers.get("idempotent-replayed") == "true"
    assert count == 1 and a.json() == b.json()
    assert listed["count"] == 2 and [x["id"] for x in listed["data"]] == [second["id"]]


def _bad_frames():
    depth = render(ring(1)[0][0])
    position, orientation = ring(1)[0]
    pickled = io.BytesIO()
    np.save(pickled, np.full((120, 160), {"a": 1}, dtype=object), allow_pickle=True)
    eight_bit = io.BytesIO()
    from PIL import Image
    Image.fromarray((depth * 100).astype(np.uint8)).save(eight_bit, format="PNG")

    def raw(data: bytes, encoding: str = "npy", **kw) -> dict:
        return {"depth": base64.b64encode(data).decode(), "encoding": encoding, "position": position,
                "orientation": orientation, **kw}

    good = frame_body(depth, position, orientation)
    return [
        ("size", frame_body(depth[:100], position, orientation), "depth_size_mismatch", "frame.depth"),
        ("png-8-bit", raw(eight_bit.getvalue(), "png"), "invalid_depth_dtype", "frame.depth"),
        ("float16", raw(npy(depth.astype(np.float16))), "invalid_depth_dtype", "frame.depth"),
        ("objects", raw(pickled.getvalue()), "invalid_depth_dtype", "frame.depth"),
        ("zeros", frame_body(np.zeros_like(depth), position, orientation), "empty_depth", "frame.depth"),
        ("nan", frame_body(np.full_like(depth, np.nan), position, orientation), "empty_depth", "frame.depth"),
        ("beyond-range", frame_body(np.full_like(depth, 5.0), position, orientation), "empty_depth", "frame.depth"),
        ("garbage", raw(b"\x93NUMPY garbage"), "invalid_depth", "frame.depth"),
        ("png-garbage", raw(b"\x89PNG\r\n\x1a\n garbage", "png"), "invalid_depth", "frame.depth"),
        ("not-base64", {**good, "depth": "%%%"}, "invalid_depth", "frame.depth"),
        ("3-d", raw(npy(np.zeros((2, 3, 4), np.float32))), "invalid_depth", "frame.depth"),
        ("too-large", raw(npy(np.zeros((4097, 2), np.uint16))), "image_too_large", "frame.depth"),
        ("quaternion-norm", {**good, "orientation": [0.0, 0.0, 0.0, 2.0]}, "invalid_orientation", "frame.orientation"),
        ("quaternion-zero", {**good, "orientation": [0.0, 0.0, 0.0, 0.0]}, "invalid_orientation", "frame.orientation"),
        ("position-inf", {**good, "position": [float("inf"), 0.0, 0.0]}, "invalid_position", "frame.position"),
        ("position-nan", {**good, "position": [0.0, float("nan"), 0.0]}, "invalid_position", "frame.position"),
        ("preset", {**good, "camera": "kinect_v9"}, "unknown_camera_preset", "frame.camera"),
        ("camera-range", {**good, "camera": {**CAMERA, "min_range": 2.0}}, "invalid_camera", "frame.camera"),
    ]


@pytest.mark.parametrize("case, body, code, field", _bad_frames(), ids=[c[0] for c in _bad_frames()])
def test_a_bad_frame_is_refused_with_its_code_and_nothing_is_stored(server, plant_id, case, body, code, field):
    with server.client() as c:
        s = scan(c, plant_id)
        r = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/frames", content=json.dumps(body),  # NaN and Infinity too
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 422 and r.json()["code"] == code, r.text
        assert r.json()["message"].startswith(field), r.text
        assert "allow_pickle" not in r.text and "Traceback" not in r.text
        assert frame_count(c, plant_id, s["id"]) == 0


def test_bad_binary_frames_and_foreign_scans(server, plant_id):
    position, orientation = ring(1)[0]
    image = png(render(position))
    with server.client() as c, server.client("b") as other:
        s = scan(c, plant_id)
        base = f"/v1/plants/{plant_id}/scans/{s['id']}/frames"
        no_pose = c.post(base, content=image, headers={"Content-Type": "image/png"})
        bad_pose = c.post(base, content=image, headers={"Content-Type": "image/png"},
                          params={"position": "1,2", "orientation": ",".join(map(str, orientation))})
        text = c.post(base, content=image, headers={"Content-Type": "text/plain"}, params=query(position, orientation))
        both = c.post(base, json=frame_body(render(position), position, orientation), params={"view_id": "v1"})
        item = frame_body(render(position), position, orientation)
        elsewhere = c.post(f"/v1/plants/{plant_id}-other/scans/{s['id']}/frames", json=item)
        foreign = other.post(base, json=item)
        foreign_get = other.get(f"/v1/plants/{plant_id}/scans/{s['id']}")
        foreign_list = other.get(f"/v1/plants/{plant_id}/scans").json()
        count = frame_count(c, plant_id, s["id"])
    assert (no_pose.status_code, no_pose.json()["code"]) == (422, "invalid_position")
    assert (bad_pose.status_code, bad_pose.json()["code"]) == (422, "invalid_position")
    assert (text.status_code, text.json()["code"]) == (415, "unsupported_media_type")
    assert (both.status_code, both.json()["code"]) == (422, "invalid_input")
    for r in (elsewhere, foreign, foreign_get):
        assert (r.status_code, r.json()["code"]) == (404, "scan_not_found"), r.text
    assert foreign_list["count"] == 0 and count == 0


def test_a_batch_with_one_bad_frame_stores_none(server, plant_id):
    items = frames(4)
    bodies = [frame_body(f["depth"], f["position"], f["orientation"]) for f in items]
    bodies[2] = {**bodies[2], "orientation": [0.0, 0.0, 1.0, 1.0]}
    with server.client() as c:
        s = scan(c, plant_id)
        r = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/frames/batch", json={"frames": bodies})
        assert (r.status_code, r.json()["code"]) == (422, "invalid_orientation")
        assert r.json()["message"].startswith("frames[2].orientation"), r.text
        assert frame_count(c, plant_id, s["id"]) == 0
        empty = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/frames/batch", json={"frames": []})
        assert (empty.status_code, empty.json()["code"]) == (422, "validation_error")


def test_a_frame_looking_away_from_the_prior_is_refused_in_every_form(server, plant_id):
    items = frames(3)
    position = items[0]["position"]
    away = look_away(position).tolist()  # the plant's image, the optical axis turned away from it
    bodies = [frame_body(f["depth"], f["position"], f["orientation"]) for f in items]
    with server.client() as c:
        c.put(f"/v1/plants/{plant_id}/prior", content=npy(scene_points(2000)), headers=NPY)
        s = scan(c, plant_id)
        base = f"/v1/plants/{plant_id}/scans/{s['id']}/frames"
        one = c.post(base, json=frame_body(items[0]["depth"], position, away))
        binary = c.post(base, content=png(items[0]["depth"]), headers={"Content-Type": "image/png"},
                        params=query(position, away))
        batch = c.post(f"{base}/batch", json={"frames": [*bodies[:2], {**bodies[2], "orientation": away}]})
        refused = frame_count(c, plant_id, s["id"])
        good = c.post(base, json=bodies[0])
        accepted = frame_count(c, plant_id, s["id"])
    for r, field in ((one, "frame"), (binary, "frame"), (batch, "frames[2]")):
        assert (r.status_code, r.json()["code"]) == (422, "frame_misses_plant"), r.text
        message = r.json()["message"]
        assert message.startswith(f"{field}: the frame does not look at the plant"), message
        assert "the plant's prior" in message and "optical frame (z forward" in message
        details = r.json()["details"]
        assert details["inside_fraction"] < 0.01 and details["centroid_distance"] > 0.1
    assert refused == 0 and good.status_code == 201 and accepted == 1


def test_without_a_prior_a_frame_is_checked_against_the_scans_earlier_frames(server, plant_id):
    items = frames(3)
    bodies = [frame_body(f["depth"], f["position"], f["orientation"]) for f in items]
    away = {**bodies[1], "orientation": look_away(items[1]["position"]).tolist()}
    with server.client() as c:
        s = scan(c, plant_id)
        base = f"/v1/plants/{plant_id}/scans/{s['id']}/frames"
        batch = c.post(f"{base}/batch", json={"frames": [bodies[0], away]})  # its first frame is the reference
        empty = frame_count(c, plant_id, s["id"])
        first = c.post(base, json=bodies[0])
        refused = c.post(base, json=away)
        rest = c.post(f"{base}/batch", json={"frames": bodies[1:]})
        count = frame_count(c, plant_id, s["id"])
    assert (batch.status_code, batch.json()["code"]) == (422, "frame_misses_plant") and empty == 0
    assert batch.json()["message"].startswith("frames[1]") and "the scan's earlier frames" in batch.json()["message"]
    assert first.status_code == 201 and (refused.status_code, refused.json()["code"]) == (422, "frame_misses_plant")
    assert rest.status_code == 201 and count == 3


def test_a_scan_holds_at_most_max_scan_frames(server, plant_id):
    tiny = {"width": 4, "height": 3, "fx": 4.0, "fy": 4.0, "cx": 1.5, "cy": 1.0, "max_range": 1.0}
    body = frame_body(np.full((3, 4), 0.5, np.float32), [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    with server.client() as c:
        s = scan(c, plant_id, camera=tiny)
        for _ in range(4):  # 4 x 64 = 256, the default limit
            r = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/frames/batch", json={"frames": [body] * 64})
            assert r.status_code == 201, r.text
        over = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/frames", json=body)
        assert (over.status_code, over.json()["code"]) == (422, "too_many_frames")
        assert "256" in over.json()["message"] and frame_count(c, plant_id, s["id"]) == 256


@pytest.mark.parametrize("body, code", [
    ({"camera": "kinect_v9"}, "unknown_camera_preset"),
    ({"camera": {"width": 160, "height": 120, "K": [150.0, 1.0, 79.5, 0, 150.0, 59.5, 0, 0, 1]}}, "invalid_camera"),
    ({"camera": {**CAMERA, "width": 5000}}, "image_too_large"),
    ({"fusion": {"voxel_size": -1.0}}, "invalid_input"),
    ({"fusion": {"no_such_setting": 1}}, "invalid_input"),
    ({"fusion": {"voxel_size": 0.00001}}, "invalid_input"),
    ({"depth_scale": 0.0}, "validation_error"),
    ({"camera": {"width": 160}}, "validation_error"),
], ids=["preset", "skew", "too-large", "voxel", "unknown-setting", "too-fine", "depth-scale", "camera-fields"])
def test_a_bad_scan_is_refused_and_not_created(server, plant_id, body, code):
    with server.client() as c:
        r = c.post(f"/v1/plants/{plant_id}/scans", json={"camera": CAMERA, **body})
        assert (r.status_code, r.json()["code"]) == (422, code), r.text
        assert c.get(f"/v1/plants/{plant_id}/scans").json()["count"] == 0


def test_model_and_mesh_of_a_scan_never_fused_are_404_naming_the_fuse_route(server, plant_id):
    with server.client() as c:
        s = scan(c, plant_id)
        for what in ("model", "mesh"):
            r = c.get(f"/v1/plants/{plant_id}/scans/{s['id']}/{what}")
            assert (r.status_code, r.json()["code"]) == (404, "not_fused")
            assert f"POST /v1/plants/{plant_id}/scans/{s['id']}/fuse" in r.json()["message"]
        empty = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/fuse")
        assert (empty.status_code, empty.json()["code"]) == (422, "empty_scan")
        missing = c.post(f"/v1/plants/{plant_id}/scans/scan_missing/fuse")
        assert (missing.status_code, missing.json()["code"]) == (404, "scan_not_found")


# -- fusion ---------------------------------------------------------------------------------


def library_fusion(items: list[dict], prior: np.ndarray | None = None):
    """The library's fusion of the same frames (the oracle of the service's)."""
    from tpvp.fusion import FusionConfig, fuse_frames
    from tpvp.scan_inputs import fusion_plant_scale, scan_camera, scan_frame

    camera = scan_camera(CAMERA)
    checked = [scan_frame(f["depth"], camera, position=f["position"], orientation=f["orientation"],
                          view_id=f["view_id"]) for f in items]
    return fuse_frames(checked, plant_scale=fusion_plant_scale(FusionConfig(), prior))


def test_fuse_download_and_a_stale_fusion(server, plant_id, tmp_path):
    import open3d as o3d

    items = frames(7)
    ready(server)
    with server.client() as c:
        s = scan(c, plant_id)
        add_batch(c, plant_id, s["id"], items[:6])
        fused = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/fuse")
        again = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/fuse")
        points = np.load(io.BytesIO(c.get(fused.json()["model_url"]).content))
        as_json = c.get(fused.json()["model_url"], params={"format": "json"}).json()
        ply = c.get(fused.json()["model_url"], params={"format": "ply"})
        mesh = c.get(fused.json()["mesh_url"])
        add_batch(c, plant_id, s["id"], items[6:])
        stale = [c.get(f"/v1/plants/{plant_id}/scans/{s['id']}/{what}") for what in ("model", "mesh")]
        stale_scan = c.get(f"/v1/plants/{plant_id}/scans/{s['id']}").json()
        refused = c.post(f"/v1/plants/{plant_id}/scans/{s['id']}/fuse")
        fresh = np.load(io.BytesIO(c.get(fused.json()["model_url"]).content))
    assert fused.status_code == 201 and again.status_code == 200, fused.text
    summary = fused.json()
    assert again.json() == summary and summary["frame_count"] == 6 and not summary["stale"]
    library = library_fusion(items[:6])
    np.testing.assert_allclose(points, library.points, atol=1e-9)
    assert summary["points"] == len(points) and summary["plant_scale"] == pytest.approx(library.plant_scale)
    assert [f["index"] for f in summary["frames"]] == list(range(6)) and summary["frames"][0]["view_id"] == "v0"
    assert as_json["count"] == len(points) and ply.headers["content-type"] == "application/x-ply"
    assert mesh.status_code == 200 and mesh.headers["content-type"] == "application/x-ply"
    (tmp_path / "mesh.ply").write_bytes(mesh.content)
    read = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert (len(read.vertices), len(read.triangles)) == (summary["mesh_vertices"], summary["mesh_triangles"]) != (0, 0)
    assert np.asarray(read.triangles).max() < len(read.vertices)
    for r in stale:
        assert (r.status_code, r.json()["code"]) == (409, "fusion_stale"), r.text
    assert stale_scan["fusion"]["stale"] and stale_scan["frame_count"] == 7
    assert refused.status_code == 201 and refused.json()["frame_count"] == 7
    np.testing.assert_allclose(fresh, library_fusion(items).points, atol=1e-9)


@pytest.mark.slow
def test_a_first_cycle_from_scans_to_the_plant(server, plant_id):
    """NBV on a scan before the plant exists, the scan's model as the plant's first prior, the
    next cycle's scan registered and planned on (its fusion at the prior's plant scale)."""
    from tpvp.scale import resolve_plant_scale

    first, second = frames(3), frames(4, start=0.4)
    ready(server)
    with server.client() as c:
        s1 = scan(c, plant_id, label="cycle 1")
        add_batch(c, plant_id, s1["id"], first[:2])
        nbv = c.post(f"/v1/plants/{plant_id}/nbv", json={"view_space": SPACE, "scan_id": s1["id"],
                                                          "method": "information_gain", "visited": []})
        guided = c.post(f"/v1/plants/{plant_id}/nbv", json={"view_space": SPACE, "scan_id": s1["id"]})
        add_batch(c, plant_id, s1["id"], first[2:])  # the NBV's frame: the fusion is stale now
        prior = c.put(f"/v1/plants/{plant_id}/prior", json={"scan_id": s1["id"]})
        model = np.load(io.BytesIO(c.get(f"/v1/plants/{plant_id}/scans/{s1['id']}/model").content))
        stored = np.load(io.BytesIO(c.get(prior.json()["cloud_url"]).content))

        s2 = scan(c, plant_id)
        add_batch(c, plant_id, s2["id"], second)
        unconditional = c.put(f"/v1/plants/{plant_id}/prior", json={"scan_id": s2["id"]})
        unfused = c.get(f"/v1/plants/{plant_id}/scans/{s2['id']}").json()["fusion"]
        reg = c.post(f"/v1/plants/{plant_id}/register", json={"scan_id": s2["id"]})
        plan = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": SPACE, "scan_id": s2["id"], "visited": []})
        plan_reg = c.get(f"/v1/plants/{plant_id}/registrations/{plan.json().get('registration_id')}").json()
        fusion = c.get(f"/v1/plants/{plant_id}/scans/{s2['id']}").json()["fusion"]
        deleted = c.delete(f"/v1/plants/{plant_id}")
        gone = c.get(f"/v1/plants/{plant_id}/scans").json()["count"]
    assert nbv.status_code == 200, nbv.text
    assert nbv.json()["method"] == "information_gain" and nbv.json()["view"]["id"] in nbv.json()["gains"]
    assert (guided.status_code, guided.json()["code"]) == (404, "plant_not_found")
    assert prior.status_code == 201 and prior.json()["label"] == "cycle 1", prior.text
    assert np.array_equal(stored, model) and len(model) == prior.json()["point_count"]
    assert (unconditional.status_code, unconditional.json()["code"]) == (428, "precondition_required")
    assert unfused is None  # refused before its fusion
    assert reg.status_code == 201 and reg.json()["scan_id"] == s2["id"], reg.text
    assert reg.json()["observation_points"] == fusion["points"]
    assert fusion["plant_scale"] == pytest.approx(resolve_plant_scale("auto", model), rel=1e-12)
    assert plan.status_code == 201 and plan.json()["views"], plan.text
    assert plan_reg["scan_id"] == s2["id"] and plan_reg["id"] != reg.json()["id"]
    assert deleted.status_code == 204 and gone == 0


def test_exactly_one_observation_source(server, plant_id):
    cloud = {"points": scene_points(50).tolist()}
    with server.client() as c:
        c.put(f"/v1/plants/{plant_id}/prior", content=npy(scene_points(300)), headers=NPY)
        for path, body in (("register", {"observation": cloud, "scan_id": "scan_x"}), ("register", {}),
                           ("plan", {"view_space": SPACE, "observation": cloud, "scan_id": "scan_x"}),
                           ("plan", {"view_space": SPACE, "registration_id": "reg_x", "scan_id": "scan_x"}),
                           ("nbv", {"view_space": SPACE, "observation": cloud, "scan_id": "scan_x"}),
                           ("nbv", {"view_space": SPACE})):
            r = c.post(f"/v1/plants/{plant_id}/{path}", json=body)
            assert (r.status_code, r.json()["code"]) == (422, "validation_error"), (path, r.text)
            assert "exactly one" in r.json()["message"]
        prior = c.put(f"/v1/plants/{plant_id}/prior", json={"points": cloud["points"], "scan_id": "scan_x"})
        assert (prior.status_code, prior.json()["code"]) == (422, "validation_error")
        for path in ("register", "nbv"):
            r = c.post(f"/v1/plants/{plant_id}/{path}", json={"view_space": SPACE, "scan_id": "scan_x"}
                       if path == "nbv" else {"scan_id": "scan_x"})
            assert (r.status_code, r.json()["code"]) == (404, "scan_not_found"), r.text
