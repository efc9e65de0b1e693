"""The SDK's scan methods over HTTP (blocking and asyncio) and in process: frames as arrays and as
PNG / NPY bytes, batches split at 64 frames, fusion, the fused model and mesh, the scan as the
observation of register / nbv / plan and as the next prior, and the errors with their codes."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

import tpvp_client as tc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from scan_testlib import CAMERA, frames, look_away, npy, png, scene_points  # noqa: E402 - after the path above

TINY = {"width": 4, "height": 3, "fx": 4.0, "fy": 4.0, "cx": 1.5, "cy": 1.0, "max_range": 1.0}
SPACE = tc.ViewSpaceSpec.preset("hemisphere", n=16, center=(0.0, 0.0, 0.07), radius=0.32)


@pytest.fixture(params=["http", "local"])
def sdk(request, client):
    return client if request.param == "http" else tc.Client.in_process()


def frame_ins(items: list[dict]) -> list[tc.FrameIn]:
    return [tc.FrameIn(f["depth"], f["position"], f["orientation"], view_id=f["view_id"]) for f in items]


def test_frames_in_every_form_and_a_fused_model(sdk, plant_id):
    items = frames(5)
    scan = sdk.create_scan(plant_id, camera=CAMERA, label="cycle 1")
    assert (scan.frame_count, scan.fusion, scan.camera.width, scan.label) == (0, None, 160, "cycle 1")
    f0, f1, f2, f3 = items[:4]
    got = [sdk.add_frame(plant_id, scan.id, f0["depth"], position=f0["position"], orientation=f0["orientation"],
                         view_id="v0"),  # float32 metres
           sdk.add_frame(plant_id, scan.id, np.rint(f1["depth"] / 1e-4).astype(np.uint16), position=f1["position"],
                         orientation=f1["orientation"], depth_scale=1e-4),
           sdk.add_frame(plant_id, scan.id, png(f2["depth"]), position=f2["position"], orientation=f2["orientation"]),
           sdk.add_frame(plant_id, scan.id, npy(f3["depth"].astype(np.float64)), position=f3["position"],
                         orientation=f3["orientation"], camera=CAMERA)]
    rest = sdk.add_frames(plant_id, scan.id, frame_ins(items[4:]))
    assert [f.index for f in got + rest] == [0, 1, 2, 3, 4] and got[0].view_id == "v0" and rest[0].view_id == "v4"
    assert all(f.valid_pixels == int((i["depth"] > 0).sum()) for f, i in zip(got + rest, items))
    assert np.allclose(got[2].pose.matrix[:3, 3], f2["position"])

    with pytest.raises(tc.NotFoundError) as info:
        sdk.download_scan_model(plant_id, scan.id)
    assert info.value.code == "not_fused"
    fusion = sdk.fuse_scan(plant_id, scan.id)
    assert fusion.frame_count == 5 and not fusion.stale and fusion.points > 100
    points = sdk.download_scan_model(plant_id, scan.id)
    mesh = sdk.download_scan_mesh(plant_id, scan.id)
    assert points.shape == (fusion.points, 3) and mesh.startswith(b"ply\nformat binary_little_endian 1.0\n")
    assert f"element face {fusion.mesh_triangles}\n".encode() in mesh
    assert sdk.fuse_scan(plant_id, scan.id) == fusion  # already fused: the stored fusion

    sdk.add_frame(plant_id, scan.id, f0["depth"], position=f0["position"], orientation=f0["orientation"])
    with pytest.raises(tc.ConflictError) as info:
        sdk.download_scan_mesh(plant_id, scan.id)
    assert (info.value.status_code, info.value.code) == (409, "fusion_stale")
    stored = sdk.get_scan(plant_id, scan.id)
    assert stored.frame_count == 6 and stored.fusion.stale and not stored.fused
    assert [s.id for s in sdk.list_scans(plant_id)] == [scan.id]


def test_batches_beyond_64_frames_are_split(service, plant_id):
    sent = []
    http = httpx.Client(timeout=120, event_hooks={"request": [lambda r: sent.append(r.url.path)]})
    body = tc.FrameIn(np.full((3, 4), 0.5, np.float32), [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    with tc.Client(service.base_url, api_key=service.api_key, http_client=http) as c:
        scan = c.create_scan(plant_id, camera=TINY)
        added = c.add_frames(plant_id, scan.id, [body] * 70)
    http.close()
    assert [f.index for f in added] == list(range(70))
    assert sent.count(f"/v1/plants/{plant_id}/scans/{scan.id}/frames/batch") == 2


def test_bad_input_fails_the_same_way_over_http_and_in_process(client, plant_id):
    local = tc.Client.in_process()
    f = frames(1)[0]
    for c in (client, local):
        scan = c.create_scan(plant_id, camera=CAMERA)
        for kwargs, code in (({"depth": f["depth"][:100]}, "depth_size_mismatch"),
                             ({"depth": f["depth"].astype(np.float16)}, "invalid_depth_dtype"),
                             ({"depth": np.zeros_like(f["depth"])}, "empty_depth"),
                             ({"orientation": [0.0, 0.0, 0.0, 2.0]}, "invalid_orientation"),
                             ({"camera": "kinect_v9"}, "unknown_camera_preset"),
                             ({"depth": b"\x89PNG\r\n\x1a\n not really"}, "invalid_depth")):
            call = {"depth": f["depth"], "position": f["position"], "orientation": f["orientation"], **kwargs}
            with pytest.raises(tc.UnprocessableError) as info:
                c.add_frame(plant_id, scan.id, call.pop("depth"), **call)
            assert info.value.code == code, (c, kwargs)
        bad = frame_ins(frames(3))
        bad[1] = tc.FrameIn(f["depth"], f["position"], [0.0, 0.0, 0.0, 0.0])
        with pytest.raises(tc.UnprocessableError, match=r"frames\[1\]\.orientation") as info:
            c.add_frames(plant_id, scan.id, bad)
        assert info.value.code == "invalid_orientation" and c.get_scan(plant_id, scan.id).frame_count == 0
        with pytest.raises(tc.NotFoundError) as info:
            c.get_scan(plant_id, "scan_missing")
        assert info.value.code == "scan_not_found"
        with pytest.raises(tc.UnprocessableError) as info:
            c.fuse_scan(plant_id, scan.id)
        assert info.value.code == "empty_scan"
        with pytest.raises(tc.UnprocessableError) as info:
            c.create_scan(plant_id, fusion={"voxel_size": -1})
        assert info.value.code == "invalid_input"
        # bad arguments are refused before anything is sent
        for call in (lambda: c.add_frame(plant_id, scan.id, b"not an image", position=[0, 0, 1], orientation=[0, 0, 0, 1]),
                     lambda: c.add_frame(plant_id, scan.id, f["depth"], position=[0, 1], orientation=[0, 0, 0, 1]),
                     lambda: c.add_frame(plant_id, scan.id, f["depth"], position=[np.nan, 0, 1], orientation=[0, 0, 0, 1]),
                     lambda: c.register(plant_id, scene_points(10), scan_id=scan.id),
                     lambda: c.nbv(plant_id, scan_id=scan.id),
                     lambda: c.put_prior(plant_id, scene_points(10), scan_id=scan.id)):
            with pytest.raises(ValueError):
                call()


def test_a_frame_looking_away_from_the_plant_fails_the_same_way_over_http_and_in_process(client, plant_id):
    local = tc.Client.in_process()
    items = frames(3)
    f = items[0]
    away = look_away(f["position"])
    refusals = {}
    for name, c in (("http", client), ("local", local)):
        c.put_prior(plant_id, scene_points(2000))
        scan = c.create_scan(plant_id, camera=CAMERA)
        with pytest.raises(tc.UnprocessableError) as one:
            c.add_frame(plant_id, scan.id, f["depth"], position=f["position"], orientation=away)
        batch = frame_ins(items)
        batch[2] = tc.FrameIn(items[2]["depth"], items[2]["position"], look_away(items[2]["position"]))
        with pytest.raises(tc.UnprocessableError, match=r"frames\[2\]: the frame does not look") as many:
            c.add_frames(plant_id, scan.id, batch)
        assert c.get_scan(plant_id, scan.id).frame_count == 0
        assert c.add_frame(plant_id, scan.id, f["depth"], position=f["position"], orientation=f["orientation"]).index == 0
        refusals[name] = [(e.value.status_code, e.value.code, str(e.value)) for e in (one, many)]
    assert refusals["http"][0][:2] == (422, "frame_misses_plant")
    assert refusals["http"] == refusals["local"]


@pytest.mark.slow
def test_a_cycle_from_scans(sdk, plant_id):
    """A first cycle (NBV by information gain, the scan's model as the first prior), then the next
    cycle's scan registered and planned on."""
    first = sdk.create_scan(plant_id, camera=CAMERA, label="cycle 1")
    sdk.add_frames(plant_id, first.id, frame_ins(frames(3)))
    nbv = sdk.nbv(plant_id, view_space=SPACE, scan_id=first.id, method="information_gain")
    assert nbv.view.id in nbv.gains
    prior = sdk.put_prior(plant_id, scan_id=first.id)
    assert prior.version == 1 and prior.label == "cycle 1"
    np.testing.assert_array_equal(sdk.download_prior(plant_id, 1), sdk.download_scan_model(plant_id, first.id))
    second = sdk.create_scan(plant_id, camera=CAMERA)
    sdk.add_frames(plant_id, second.id, frame_ins(frames(4, start=0.4)))
    reg = sdk.register(plant_id, scan_id=second.id)
    assert reg.scan_id == second.id and reg.observation_points == sdk.get_scan(plant_id, second.id).fusion.points
    plan = sdk.plan(plant_id, SPACE, scan_id=second.id)
    assert plan.views and sdk.get_registration(plant_id, plan.registration_id).scan_id == second.id
    guided = sdk.nbv(plant_id, view_space=SPACE, scan_id=second.id)
    assert guided.method == "prior_guided"
    sdk.delete_plant(plant_id)
    assert sdk.list_scans(plant_id).count == 0


@pytest.mark.parametrize("backend", ["http", "local"])
def test_async_client(service, plant_id, backend):
    async def run():
        async with (tc.AsyncClient(service.base_url, api_key=service.api_key, timeout=300) if backend == "http"
                    else tc.AsyncClient.in_process()) as c:
            scan = await c.create_scan(plant_id, camera=CAMERA)
            items = frames(3)
            one = await c.add_frame(plant_id, scan.id, png(items[0]["depth"]), position=items[0]["position"],
                                    orientation=items[0]["orientation"])
            more = await c.add_frames(plant_id, scan.id, frame_ins(items[1:]))
            fusion = await c.fuse_scan(plant_id, scan.id)
            points = await c.download_scan_model(plant_id, scan.id)
            mesh = await c.download_scan_mesh(plant_id, scan.id)
            listed = await c.list_scans(plant_id)
            return one, more, fusion, points, mesh, listed, await c.get_scan(plant_id, scan.id)

    one, more, fusion, points, mesh, listed, scan = asyncio.run(run())
    assert [one.index, *[f.index for f in more]] == [0, 1, 2] and isinstance(fusion, tc.Fusion)
    assert points.shape == (fusion.points, 3) and mesh.startswith(b"ply\n")
    assert listed.count == 1 and scan.fused and scan.fusion == fusion
