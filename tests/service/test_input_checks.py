"""Requests that are wrong get a 4xx naming what is wrong (over HTTP, the server's real answers)."""

from __future__ import annotations

import base64
import io
import json

import numpy as np

from tpvp.data.series import bundled_series, series_pairs

from service_testlib import cloud

NPY = {"Content-Type": "application/x-npy"}


def npy(points: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, points, allow_pickle=False)
    return buffer.getvalue()


def b64(points: np.ndarray) -> str:
    return base64.b64encode(npy(points)).decode()


def _views(*orientations):
    return [{"id": f"v{i}", "position": [0.4, 0.1 * i, 0.1], "orientation": list(q)} for i, q in enumerate(orientations)]


def test_a_view_that_is_not_a_unit_quaternion_is_refused_naming_it_and_its_norm(server, plant_id):
    with server.client() as c:
        r = c.post("/v1/path", json={"views": _views([0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 2])})
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["code"] == "invalid_orientation"
        assert body["message"].startswith("views[2] (id 'v2') orientation must be a unit quaternion (x, y, z, w); "
                                          "its norm is 2 ")
        assert body["details"] == {"norm": 2.0}
        # float noise is normalised, as before
        assert c.post("/v1/path", json={"views": _views([0, 0, 0, 1.0009], [0, 0, 0, 1])}).status_code == 200


def test_a_plan_on_views_that_are_not_unit_quaternions_is_refused_before_any_work(server, plant_id):
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", json={"points": cloud(300, 0).tolist()}).status_code == 201
        body = {"view_space": {"views": _views([0, 0, 0, 1], [0, 0, 1.5, 0])},
                "observation": {"points": cloud(60, 1).tolist()}}
        r = c.post(f"/v1/plants/{plant_id}/plan", json=body)
        assert (r.status_code, r.json()["code"]) == (422, "invalid_orientation"), r.text
        assert r.json()["message"].startswith("views[1] (id 'v1') orientation must be a unit quaternion")
        assert c.get(f"/v1/plants/{plant_id}/registrations").json()["count"] == 0


def test_a_plan_whose_view_space_cannot_see_the_plant_is_refused_naming_why(server, plant_id):
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", json={"points": cloud(400, 0).tolist()}).status_code == 201
        blind = {"preset": "hemisphere", "center": [1.25, 0.05, 0.05]}  # the plant stands 1.2 m off its centre
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": blind, "observation": {"points": cloud(400, 1).tolist()}})
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["code"] == "invalid_input"
        assert body["message"].startswith("the view space cannot see the plant: no view sees any of the plant's ")
        assert body["details"]["visible_voxels"] == 0 and body["details"]["surface_voxels"] > 0
        assert c.get(f"/v1/plants/{plant_id}/plans").json()["count"] == 0


def test_nothing_to_plan_answers_full_coverage_with_no_uncovered_voxels(server, plant_id):
    pair = series_pairs(next(s for s in bundled_series() if s.name == "tomato"), last=1)[0]
    space = {"preset": "hemisphere", "n": 32}
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=npy(pair.prior), headers=NPY).status_code == 201
        # every view visited: nothing left to plan, and the plant's inside is seen by none of them
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": space, "visited": [str(i) for i in range(32)],
                                                         "observation": {"data": b64(pair.current), "format": "npy"}})
        assert r.status_code == 201, r.text
        plan = r.json()
        assert plan["views"] == [] and "nothing_to_plan" in plan["flags"]
        assert (plan["predicted_coverage"], plan["uncovered_voxels"]) == (1.0, 0)
        assert plan["surface_voxels"] > plan["unseeable_voxels"] > 0


def test_ten_megabytes_of_random_bytes_as_npy_get_the_projects_own_message(server, plant_id):
    garbage = np.random.default_rng(7).bytes(10 * 1024 * 1024)
    with server.client() as c:
        r = c.put(f"/v1/plants/{plant_id}/prior", content=garbage, headers=NPY)
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "invalid_cloud"
        assert r.json()["message"].startswith("not an NPY file: expected the magic bytes b'\\x93NUMPY', found "
                                              "10485760 bytes starting b'")
        assert "pickle" not in r.json()["message"]
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(50)), headers={"Content-Type": "application/x-ply"})
        assert (r.status_code, r.json()["code"]) == (422, "invalid_cloud")
        assert r.json()["message"] == "not a PLY file: expected a header starting 'ply', found an NPY file"
        assert c.get(f"/v1/plants/{plant_id}").status_code == 404  # nothing stored


def test_a_json_route_without_a_json_content_type_names_the_header(server, plant_id):
    body = json.dumps({"views": _views([0, 0, 0, 1], [0, 0, 0, 1])}).encode()
    with server.client() as c:
        r = c.post("/v1/path", content=body)  # httpx sends no Content-Type for raw bytes
        assert r.status_code == 415, r.text
        assert r.json() == {"code": "unsupported_media_type", "details": None, "message":
                            "the Content-Type header is missing: this route takes a JSON body; send it with "
                            "Content-Type: application/json"}
        r = c.post(f"/v1/plants/{plant_id}/plan", content=body, headers={"Content-Type": "text/plain"})
        assert (r.status_code, r.json()["message"]) == (415, "the Content-Type header is 'text/plain': this route "
                                                        "takes a JSON body; send it with Content-Type: application/json")
        # a JSON body that is not an object is still the validation error it was
        r = c.post("/v1/path", content=b"[]", headers={"Content-Type": "application/json"})
        assert (r.status_code, r.json()["code"]) == (422, "validation_error")
        r = c.put(f"/v1/plants/{plant_id}/prior", content=npy(cloud(50)))
        assert (r.status_code, r.json()["message"]) == (415, "prior: the Content-Type header is missing; send one of "
                                                        "application/x-npy, application/x-ply, application/x-pcd, "
                                                        "application/json")


def test_a_prior_in_centimetres_and_an_observation_in_metres_are_refused_naming_the_factor(server, plant_id):
    pair = series_pairs(next(s for s in bundled_series() if s.name == "tomato"), last=1)[0]
    seedling = 0.2  # a plant of about 5 cm: in centimetres its prior is a 4.5 "m" plant, under the extent limit
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=npy(pair.prior * seedling * 100), headers=NPY).status_code == 201
        for route, extra in (("register", {}), ("plan", {"view_space": {"preset": "hemisphere", "n": 8}})):
            r = c.post(f"/v1/plants/{plant_id}/{route}",
                       json={"observation": {"data": b64(pair.current * seedling), "format": "npy"}, **extra})
            assert r.status_code == 422, r.text
            body = r.json()
            assert body["code"] == "unit_mismatch"
            assert body["message"].startswith("the prior is about 100x the observation: centimetres vs metres?")
            assert (body["details"]["factor"], body["details"]["larger"]) == (100, "prior")
        assert c.get(f"/v1/plants/{plant_id}/registrations").json()["count"] == 0
