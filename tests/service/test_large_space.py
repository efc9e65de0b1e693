"""A 1000-view custom space over real HTTP: explicit views and the box builder give the
library's plan; the view-count limit is a 422 naming it."""

from __future__ import annotations

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import ready

pytestmark = pytest.mark.slow

NPY = {"Content-Type": "application/x-npy"}
#: Deterministic CP-SAT, so the server and the library return the same one of several optimal covers.
#: Deterministic path too: beyond 15 views its default search runs against the clock.
CONFIG = {"profile": "paper", "visibility": {"table": True}, "setcover": {"deterministic": True},
          "path": {"deterministic": True}}


@pytest.fixture(scope="module")
def case():
    from tpvp.bench.large_space import large_space_case

    return large_space_case(1000)


def _box_body(pair, n=1000):
    from tpvp.bench.large_space import box_parameters

    return {"kind": "box", **box_parameters(pair.current, n)}


def test_thousand_view_space_plans_as_the_library(server, plant_id, case):
    from tpvp.cycle import config_with_overrides, plan_cycle
    from tpvp.registration import register

    pair, space, _, visited, observation = case
    ready(server)
    cfg = config_with_overrides(CONFIG)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(pair.prior, "npy"), headers=NPY).status_code == 201
        reg = c.post(f"/v1/plants/{plant_id}/register", content=encode_cloud(observation, "npy"), headers=NPY)
        assert reg.status_code == 201, reg.text
        reg = reg.json()
        warped = np.load(__import__("io").BytesIO(c.get(reg["approximation_url"], params={"cloud": "warped"}).content))
        explicit = {"views": [{"id": v.id, "position": v.position.tolist(), "orientation": v.orientation.tolist()}
                              for v in space]}
        plans = {}
        for name, view_space in (("explicit", explicit), ("builder", {"builder": _box_body(pair)})):
            r = c.post(f"/v1/plants/{plant_id}/plan", json={
                "view_space": view_space, "visited": visited, "registration_id": reg["id"], "config": CONFIG})
            assert r.status_code == 201, r.text
            plans[name] = r.json()

    lib_reg = register(pair.prior, observation, config=cfg.registration)
    lib_reg = type(lib_reg)(**{**lib_reg.__dict__, "warped": warped})
    lib = plan_cycle(pair.prior, observation, space, visited=visited, config=cfg, registration=lib_reg)
    assert lib.solver_status == "optimal" and len(lib.views) > 5
    for plan in plans.values():
        assert plan["solver_status"] == lib.solver_status
        assert plan["objective"] == pytest.approx(lib.objective)
        assert [v["id"] for v in plan["views"]] == list(lib.view_ids)
        assert plan["predicted_coverage"] == pytest.approx(lib.predicted_coverage, abs=1e-12)
        for v in plan["views"]:
            view = space.get(v["id"])
            np.testing.assert_allclose(v["position"], view.position, rtol=0, atol=1e-12)
            np.testing.assert_allclose(v["orientation"], view.orientation, rtol=0, atol=1e-12)


def test_more_views_than_the_limit_is_422_naming_it(server, plant_id, case):
    pair, space, _, visited, observation = case
    ready(server)
    with server.client() as c:
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"builder": _box_body(pair, n=2001)}, "visited": [],
            "observation": {"points": [[0.0, 0.0, 0.0]] * 10}})
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "too_many_views"
        assert r.json()["message"] == "2001 views exceed the limit of 2000"
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"builder": {**_box_body(pair), "kind": "cone"}}, "visited": [],
            "observation": {"points": [[0.0, 0.0, 0.0]] * 10}})
        assert r.status_code == 422 and r.json()["code"] == "validation_error"
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"builder": {**_box_body(pair), "clearance": 5.0}}, "visited": [],
            "observation": {"points": [[0.0, 0.0, 0.0]] * 10}})
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "invalid_input" and "no candidate position" in r.json()["message"]
        # repeated band labels: a semantic refusal (the schema cannot say "unique by label")
        band = {"label": "low", "z_min": 0.0, "z_max": 0.1}
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"builder": {**_box_body(pair), "bands": [band, band]}}, "visited": [],
            "observation": {"points": [[0.0, 0.0, 0.0]] * 10}})
        assert r.status_code == 422, r.text
        assert r.json() == {**r.json(), "code": "invalid_input", "message": "height band labels must be unique"}
