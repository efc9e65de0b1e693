"""Requests that are wrong get a 4xx naming what is wrong (over HTTP, the server's real answers)."""

from __future__ import annotations

import numpy as np

from service_testlib import cloud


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
