"""A true-size plant in metres, planned with a camera preset over real HTTP, against the library;
and the camera / plant-scale input errors (422 naming the field)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import ready

pytestmark = pytest.mark.slow

NPY = {"Content-Type": "application/x-npy"}
VISITED = ["17", "8"]
RADIUS = 0.12  # m: the bundled tomato is about 3 cm in radius; the D405 sees 7-50 cm


@pytest.fixture(scope="module")
def seedling():
    """The bundled tomato 03-08 -> 03-10 as it was scanned (file millimetres -> metres), a
    hemisphere of 0.12 m around the prior, and the D405's observation of views 17 and 8."""
    from tpvp.data.series import bundled_series
    from tpvp.scale import plant_radius
    from tpvp.sim.camera import Camera
    from tpvp.sim.scanner import GroundTruth, Scanner
    from tpvp.viewspace import hemisphere

    frames = {f.name: f for f in next(s for s in bundled_series() if s.name == "tomato").frames}
    prior, current = frames["03-08"].load() / 1000.0, frames["03-10"].load() / 1000.0
    center = prior.mean(axis=0)
    space = hemisphere(radius=RADIUS, center=center)
    s = plant_radius(current) / 0.12
    scanner = Scanner(GroundTruth.from_points(current, 0.002 * s), camera=Camera.preset("realsense_d405"),
                      table=True, table_size=0.4 * s)
    observation = np.vstack([scanner.capture(space.get(v)).points for v in VISITED])
    return prior, observation, space, [float(c) for c in center]


def test_true_size_plant_with_a_camera_preset_matches_the_library(server, plant_id, seedling):
    from tpvp.cycle import config_with_overrides, plan_cycle, register_and_inflate

    prior, observation, space, center = seedling
    # one CP-SAT worker and the clock-free path: the same input gives the same plan on both sides
    overrides = {"visibility": {"table": True}, "setcover": {"num_workers": 1}, "path": {"deterministic": True}}
    ready(server)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(prior, "npy"), headers=NPY).status_code == 201
        reg = c.post(f"/v1/plants/{plant_id}/register", content=encode_cloud(observation, "npy"), headers=NPY)
        assert reg.status_code == 201, reg.text
        reg = reg.json()
        warped = np.load(io.BytesIO(c.get(reg["approximation_url"], params={"cloud": "warped"}).content))
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"preset": "hemisphere", "center": center, "radius": RADIUS}, "visited": VISITED,
            "registration_id": reg["id"], "camera": "realsense_d405", "config": overrides})
    assert r.status_code == 201, r.text
    plan = r.json()
    cfg = config_with_overrides(overrides)
    lib_reg = register_and_inflate(prior, observation, cfg)
    assert reg["plant_scale"] == pytest.approx(lib_reg.plant_scale, rel=1e-12)
    assert 0.15 < reg["plant_scale"] < 0.25  # a 3 cm seedling, not the paper's 12 cm plant
    stored = type(lib_reg.registration)(**{**lib_reg.registration.__dict__, "warped": warped})
    lib = plan_cycle(prior, observation, space, visited=VISITED, config=cfg, registration=stored,
                     camera="realsense_d405")
    assert plan["plant_scale"] == pytest.approx(lib.plant_scale, rel=1e-12)
    assert [v["id"] for v in plan["views"]] == list(lib.view_ids)
    assert plan["predicted_coverage"] == pytest.approx(lib.predicted_coverage, abs=1e-12)
    assert plan["solver_status"] == lib.solver_status


def test_camera_and_plant_scale_errors_name_the_field(server, plant_id, seedling):
    prior, observation, _, center = seedling
    space = {"preset": "hemisphere", "center": center, "radius": RADIUS}
    obs = {"points": observation[::40].tolist()}
    good = {"width": 848, "height": 480, "fx": 446.8, "fy": 433.0, "cx": 424, "cy": 240, "min_range": 0.07,
            "max_range": 0.5}
    ready(server)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(prior, "npy"), headers=NPY).status_code == 201
        cases = [
            ({**good, "fx": 0}, "camera.fx"), ({**good, "height": -480}, "camera.height"),
            ({**good, "distortion": [0.1, 0.0]}, "camera.distortion"), ("kinect_v1", "camera preset must be one of"),
        ]
        for camera, needle in cases:
            for route, body in (("plan", {"view_space": space, "visited": VISITED, "observation": obs}),
                                ("nbv", {"view_space": space, "visited": VISITED, "observation": obs})):
                r = c.post(f"/v1/plants/{plant_id}/{route}", json={**body, "camera": camera})
                assert r.status_code == 422, (route, camera, r.text)
                assert r.json()["code"] == "validation_error" and needle in r.json()["message"], r.text
        # a rule across fields is the library's, checked with the request
        for route in ("plan", "nbv"):
            r = c.post(f"/v1/plants/{plant_id}/{route}", json={"view_space": space, "visited": VISITED,
                                                               "observation": obs, "camera": {**good, "min_range": 0.5}})
            assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text
            assert "camera.min_range" in r.json()["message"], r.text
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": space, "visited": VISITED, "observation": obs,
                                                         "config": {"plant_scale": -2}})
        assert r.status_code == 422 and r.json()["code"] == "invalid_input" and "plant_scale" in r.json()["message"]
        r = c.post(f"/v1/plants/{plant_id}/nbv", json={"view_space": space, "visited": VISITED, "observation": obs,
                                                        "plant_scale": 0})
        assert r.status_code == 422 and r.json()["code"] == "validation_error" and "plant_scale" in r.json()["message"]


def test_a_view_space_the_camera_cannot_see_from_is_refused_with_the_distances(server, plant_id, seedling):
    prior, observation, _, center = seedling
    far = {"preset": "hemisphere", "center": center, "radius": 2.0}  # 2 m away; the D405 reaches 0.5 m
    ready(server)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(prior, "npy"), headers=NPY).status_code == 201
        for route, extra in (("plan", {"observation": {"points": observation[::20].tolist()}}),
                             ("nbv", {"observation": {"points": observation[::20].tolist()}})):
            r = c.post(f"/v1/plants/{plant_id}/{route}", json={"view_space": far, "visited": ["17"],
                                                               "camera": "realsense_d405", **extra})
            assert r.status_code == 422, r.text
            body = r.json()
            assert body["code"] == "invalid_input" and "camera cannot see the plant" in body["message"]
            assert "range is 0.070-0.500 m" in body["message"] and "views are 1.9" in body["message"]
