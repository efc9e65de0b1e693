"""A full cycle over HTTP (prior -> register -> plan -> path) against the library on the same
inputs, idempotent replay, NBV, and the planning error paths; on SQLite and PostgreSQL."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import ready

pytestmark = pytest.mark.slow

NPY = {"Content-Type": "application/x-npy"}
VISITED = ["17", "8"]


@pytest.fixture(scope="module")
def case():
    from tpvp_service.bench import _case

    pair, space, observation = _case("hemisphere")
    return pair.prior, space, observation


def b64(points: np.ndarray) -> dict:
    return {"data": base64.b64encode(encode_cloud(points, "npy")).decode(), "format": "npy"}


def load(content: bytes) -> np.ndarray:
    return np.load(io.BytesIO(content))


@pytest.fixture
def registered(server, plant_id, case):
    """A plant with its prior, and one registration of the case's observation."""
    prior, space, observation = case
    ready(server)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(prior, "npy"), headers=NPY).status_code == 201
        r = c.post(f"/v1/plants/{plant_id}/register", content=encode_cloud(observation, "npy"),
                   headers={**NPY, "Idempotency-Key": f"reg-{plant_id}"})
    assert r.status_code == 201, r.text
    return r.json()


def test_full_cycle_matches_library(server, plant_id, case, registered):
    from tpvp.inflation import inflate
    from tpvp.cycle import PlannerConfig, plan_cycle, register_and_inflate, scaled

    prior, space, observation = case
    reg = registered
    cfg = PlannerConfig()  # what the service plans with when not told otherwise
    assert reg["prior_version"] == 1 and reg["observation_points"] == len(observation)
    assert reg["chamfer_after"] < reg["chamfer_before"]
    lib_out = register_and_inflate(prior, observation, cfg)
    lib_reg = lib_out.registration
    assert reg["plant_scale"] == pytest.approx(lib_out.plant_scale, rel=1e-12)
    assert reg["chamfer_before"] == pytest.approx(lib_reg.chamfer_before, rel=1e-9)
    assert reg["chamfer_after"] == pytest.approx(lib_reg.chamfer_after, rel=0.05, abs=2e-4)
    assert reg["alignment"] == lib_reg.alignment  # the choice between warp, rigid and the prior

    with server.client() as c:
        warped = load(c.get(reg["approximation_url"], params={"cloud": "warped"}).content)
        approx = load(c.get(reg["approximation_url"]).content)
        assert np.array_equal(load(c.get(reg["approximation_url"], params={"cloud": "observation"}).content), observation)
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"preset": "hemisphere"}, "visited": VISITED, "registration_id": reg["id"],
            "include_path": True})
        assert r.status_code == 201, r.text
        plan = r.json()
        # the same inputs in the library: the stored warp as the registration
        assert np.allclose(approx, inflate(warped, observation,
                                           config=scaled(cfg, lib_out.plant_scale).inflation).approximation)
        lib_reg_stored = type(lib_reg)(**{**lib_reg.__dict__, "warped": warped})
        lib = plan_cycle(prior, observation, space, visited=VISITED, config=cfg, registration=lib_reg_stored)
        assert plan["registration_id"] == reg["id"] and plan["prior_version"] == 1
        assert plan["solver_status"] == lib.solver_status
        assert plan["objective"] == pytest.approx(lib.objective)
        assert len(plan["views"]) == len(lib.views)
        assert plan["predicted_coverage"] == pytest.approx(lib.predicted_coverage, abs=1e-9)
        assert plan["uncovered_voxels"] == lib.uncovered_voxels
        assert [v["id"] for v in plan["views"]] == list(lib.view_ids)
        for v in plan["views"]:
            view = space.get(v["id"])
            assert np.allclose(v["position"], view.position) and np.allclose(v["orientation"], view.orientation)
        assert set(plan["stage_seconds"]) >= {"registration", "inflation", "visibility", "setcover", "path"}
        # the plan's path against POST /v1/path on the same views from the same start
        path = plan["path"]
        assert path["order"][0] == VISITED[-1] and path["order"][1:] == [v["id"] for v in plan["views"]]
        views = [{"id": VISITED[-1], "position": space.get(VISITED[-1]).position.tolist(),
                  "orientation": space.get(VISITED[-1]).orientation.tolist()}] + \
                [{"id": v["id"], "position": v["position"], "orientation": v["orientation"]} for v in plan["views"]]
        alone = c.post("/v1/path", json={"views": views, "start": VISITED[-1], "metric": path["metric"]}).json()
        assert alone["total_cost"] == pytest.approx(path["total_cost"], rel=1e-9)
        # it is stored
        assert _stored(c.get(f"/v1/plants/{plant_id}/plans/{plan['id']}").json()) == _stored(plan)
        assert [p["id"] for p in c.get(f"/v1/plants/{plant_id}/plans").json()["data"]] == [plan["id"]]
        plant = c.get(f"/v1/plants/{plant_id}").json()
        assert plant["latest_plan_id"] == plan["id"] and plant["latest_registration_id"] == reg["id"]
        metrics = c.get("/metrics").text
    assert 'tpvp_plan_stage_duration_seconds_count{stage="setcover"}' in metrics
    assert f'tpvp_setcover_solver_status_total{{status="{plan["solver_status"]}"}}' in metrics


def _stored(answer: dict) -> dict:
    """An answer without its ``page_url`` (signed afresh for every answer)."""
    return {k: v for k, v in answer.items() if k != "page_url"}


def _path(url: str) -> str:
    from urllib.parse import urlsplit

    return urlsplit(url).path


def test_idempotent_register_and_plan(server, plant_id, case, registered):
    prior, space, observation = case
    with server.client() as c:
        again = c.post(f"/v1/plants/{plant_id}/register", content=encode_cloud(observation, "npy"),
                       headers={**NPY, "Idempotency-Key": f"reg-{plant_id}"})
        assert again.status_code == 201 and _stored(again.json()) == _stored(registered)
        assert again.headers["idempotent-replayed"] == "true"
        assert c.get(f"/v1/plants/{plant_id}/registrations").json()["count"] == 1  # not run twice
        other = c.post(f"/v1/plants/{plant_id}/register", content=encode_cloud(observation[:-1], "npy"),
                       headers={**NPY, "Idempotency-Key": f"reg-{plant_id}"})
        assert other.status_code == 422 and other.json()["code"] == "idempotency_key_reused"
        body = {"view_space": {"preset": "hemisphere"}, "visited": VISITED, "registration_id": registered["id"]}
        first = c.post(f"/v1/plants/{plant_id}/plan", json=body, headers={"Idempotency-Key": "plan-1"})
        second = c.post(f"/v1/plants/{plant_id}/plan", json=body, headers={"Idempotency-Key": "plan-1"})
        changed = c.post(f"/v1/plants/{plant_id}/plan", json={**body, "visited": ["17"]}, headers={"Idempotency-Key": "plan-1"})
        assert first.status_code == 201 and _stored(second.json()) == _stored(first.json())
        assert {_path(r["page_url"]) for r in (first.json(), second.json())} == {
            f"/v1/plants/{plant_id}/plans/{first.json()['id']}/view"}  # a replay signs its own page link
        assert second.headers.get("idempotent-replayed") == "true" and "idempotent-replayed" not in first.headers
        assert changed.status_code == 422 and changed.json()["code"] == "idempotency_key_reused"
        assert c.get(f"/v1/plants/{plant_id}/plans").json()["count"] == 1


def test_plan_with_inline_observation_stores_its_registration(server, plant_id, case):
    prior, space, observation = case
    ready(server)
    with server.client() as c:
        c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(prior, "npy"), headers=NPY)
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"preset": "hemisphere"}, "visited": VISITED, "observation": b64(observation),
            "config": {"setcover": {"time_limit_s": 5}}})
        assert r.status_code == 201, r.text
        reg_id = r.json()["registration_id"]
        assert reg_id and c.get(f"/v1/plants/{plant_id}/registrations/{reg_id}").status_code == 200


def test_other_tenant_cannot_use_registration(server, plant_id, registered):
    with server.client("b") as b:
        assert b.get(f"/v1/plants/{plant_id}/registrations/{registered['id']}").status_code == 404
        r = b.post(f"/v1/plants/{plant_id}/plan", json={"view_space": {"preset": "hemisphere"},
                                                       "registration_id": registered["id"]})
        assert r.status_code == 404 and r.json()["code"] == "registration_not_found"


def test_planning_error_paths(server, plant_id, case, registered):
    prior, space, observation = case
    reg_id = registered["id"]
    all_forbidden = [{"id": v.id, "position": v.position.tolist(), "orientation": v.orientation.tolist(),
                      "reachable": v.id in VISITED} for v in space]
    with server.client() as c:
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": {"preset": "hemisphere"}, "registration_id": "reg_nope"})
        assert r.status_code == 404 and r.json()["code"] == "registration_not_found"
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": {"preset": "hemisphere"}, "visited": ["999"],
                                                       "registration_id": reg_id})
        assert r.status_code == 422 and r.json()["code"] == "invalid_input" and "999" in r.json()["message"]
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": {"views": all_forbidden}, "visited": VISITED,
                                                       "registration_id": reg_id})
        assert r.status_code == 422 and r.json()["code"] == "planning_failed", r.text
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": {"preset": "hemisphere"}, "registration_id": reg_id,
                                                       "config": {"setcover": {"no_such_knob": 1}}})
        assert r.status_code == 422 and "no_such_knob" in r.json()["message"]
        r = c.post(f"/v1/plants/{plant_id}/plan", json={"view_space": {"preset": "hemisphere"}})
        assert r.status_code == 422 and r.json()["code"] == "validation_error"
        r = c.post(f"/v1/plants/{plant_id}/register", json={"observation": {"points": [[0.0, 0.0, 0.0]]}})
        assert r.status_code == 422 and r.json()["code"] == "invalid_input"
        # 2 m away, far beyond the no-overlap margin (0.05 m + one node voxel at this plant's scale)
        far = c.post(f"/v1/plants/{plant_id}/register", json={"observation": b64(observation + [2.0, 0.0, 0.0])})
        assert far.status_code == 422 and far.json()["code"] == "registration_failed", far.text
        assert "do not overlap" in far.json()["message"]
        # registration settings are nested by stage: a flat (old) key is refused by its path
        r = c.post(f"/v1/plants/{plant_id}/register", json={"observation": b64(observation),
                                                           "config": {"registration": {"w_arap": 2.0}}})
        assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text
        assert "config.registration.w_arap is not a known setting" in r.json()["message"]
        # the nested path reaches the solver: two outer iterations, no stopping test that could end earlier
        short = {"optimiser": {"iterations": 2, "coarse_iterations": 0, "relative_tolerance": 0, "loss_tolerance": 0}}
        r = c.post(f"/v1/plants/{plant_id}/register", json={"observation": b64(observation),
                                                           "config": {"registration": short}})
        assert r.status_code == 201, r.text
        assert r.json()["iterations"] == 2 and not r.json()["converged"]
        r = c.post("/v1/plants/nobody-here/register", content=encode_cloud(observation, "npy"), headers=NPY)
        assert r.status_code == 404 and r.json()["code"] == "plant_not_found"


def test_nbv(server, plant_id, case, registered):
    prior, space, observation = case
    body = {"view_space": {"preset": "hemisphere"}, "visited": VISITED, "observation": b64(observation)}
    with server.client() as c:
        guided = c.post(f"/v1/plants/{plant_id}/nbv", json=body)
        gain = c.post("/v1/plants/first-cycle-plant/nbv", json={**body, "method": "information_gain"})
        missing = c.post("/v1/plants/first-cycle-plant/nbv", json=body)
        done = c.post(f"/v1/plants/{plant_id}/nbv", json={**body, "visited": list(space.ids)})
    assert guided.status_code == 200, guided.text
    assert guided.json()["view"]["id"] not in VISITED and guided.json()["method"] == "prior_guided"
    assert guided.json()["gain"] == max(guided.json()["gains"].values())
    assert gain.status_code == 200 and gain.json()["view"]["id"] not in VISITED
    assert missing.status_code == 404 and missing.json()["code"] == "plant_not_found"
    assert done.status_code == 422 and done.json()["code"] == "planning_failed"


def test_nbv_never_chooses_a_forbidden_or_unreachable_view(server, plant_id, case, registered):
    prior, space, observation = case
    body = {"view_space": {"preset": "hemisphere"}, "visited": VISITED, "observation": b64(observation)}
    views = [{"id": v.id, "position": v.position.tolist(), "orientation": v.orientation.tolist()} for v in space]
    with server.client() as c:
        free = c.post(f"/v1/plants/{plant_id}/nbv", json=body).json()
        best = free["view"]["id"]
        barred = c.post(f"/v1/plants/{plant_id}/nbv", json={**body, "forbidden": [best]})
        # the same view marked unreachable in an explicit view space
        marked = [{**v, "reachable": v["id"] != best} for v in views]
        unreachable = c.post(f"/v1/plants/{plant_id}/nbv", json={**body, "view_space": {"views": marked}})
        unknown = c.post(f"/v1/plants/{plant_id}/nbv", json={**body, "forbidden": ["no-such-view"]})
    rest = {k: v for k, v in free["gains"].items() if k != best}
    for r in (barred, unreachable):
        assert r.status_code == 200, r.text
        assert best not in r.json()["gains"] and r.json()["view"]["id"] == max(rest, key=rest.get)
    assert unknown.status_code == 422 and "forbidden: view id 'no-such-view' is not in view space" in unknown.text
