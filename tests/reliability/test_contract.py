"""The contract says what the code does: bounded integers, declared statuses, Allow, schema rules."""

from __future__ import annotations

import httpx
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import cloud

HUGE = 2**63  # one past the largest signed 64-bit integer


def _npy(n: int = 200, seed: int = 0) -> dict:
    return {"content": encode_cloud(cloud(n, seed), "npy"), "headers": {"Content-Type": "application/x-npy"}}


@pytest.mark.parametrize("request_line", [
    ("GET", "/v1/plants?offset={huge}"),
    ("GET", "/v1/plants?limit={huge}"),
    ("GET", "/v1/plants/{plant}/prior/versions?offset={huge}"),
    ("GET", "/v1/plants/{plant}/prior/versions/{huge}"),
    ("GET", "/v1/plants/{plant}/prior/versions/{huge}/cloud"),
    ("POST", "/v1/plants/{plant}/register?prior_version={huge}"),
])
def test_integers_past_64_bits_are_422_and_keep_the_connection(server, plant_id, request_line):
    method, template = request_line
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", **_npy()).status_code == 201
        kw = _npy(50, 1) if method == "POST" else {}
        r = c.request(method, template.format(huge=HUGE, plant=plant_id), **kw)
        assert r.status_code == 422 and r.json()["code"] == "validation_error", r.text
        assert r.headers.get("connection") != "close"
        assert c.get(f"/v1/plants/{plant_id}").status_code == 200  # the same keep-alive connection


def test_a_huge_prior_version_in_a_json_body_is_422(server, plant_id):
    with server.client() as c:
        c.put(f"/v1/plants/{plant_id}/prior", **_npy())
        body = {"observation": {"points": cloud(40, 2).tolist()}, "prior_version": HUGE}
        r = c.post(f"/v1/plants/{plant_id}/register", json=body)
    assert r.status_code == 422 and r.json()["code"] == "validation_error"
    assert r.json()["details"][0]["loc"] == ["body", "prior_version"]


def test_options_and_405_name_every_method_of_the_path(server, plant_id):
    with server.client() as c:
        options = c.options(f"/v1/plants/{plant_id}")
        put = c.put(f"/v1/plants/{plant_id}")
    assert options.status_code == 405 and put.status_code == 405
    assert options.headers["allow"] == "DELETE, GET" and put.headers["allow"] == "DELETE, GET"
    assert options.json()["code"] == "method_not_allowed"


def test_every_v1_operation_declares_the_statuses_it_can_answer(server):
    doc = httpx.get(server.url + "/openapi.json").json()
    for path, item in doc["paths"].items():
        if not path.startswith("/v1"):
            continue
        for method, op in item.items():
            assert {"400", "401", "422", "500", "503"} <= set(op["responses"]), (method, path)


def test_the_exactly_one_of_rules_are_in_the_schema(server):
    schemas = httpx.get(server.url + "/openapi.json").json()["components"]["schemas"]

    def branches(name: str) -> list[tuple[list[str], list[str]]]:
        """Each branch's required fields and the fields of the other branches it lacks."""
        every = set().union(*(b["properties"] for b in schemas[name]["oneOf"]))
        return [(b["required"], sorted(every - set(b["properties"]))) for b in schemas[name]["oneOf"]]

    assert branches("CloudCreate") == [(["points"], ["data"]), (["data", "format"], ["points"])]
    assert branches("ViewSpaceCreate") == [(["preset"], ["builder", "views"]), (["views"], ["builder", "preset"]),
                                           (["builder"], ["preset", "views"])]
    assert branches("PlanCreate") == [(["view_space", "registration_id"], ["observation", "scan_id"]),
                                      (["view_space", "observation"], ["registration_id", "scan_id"]),
                                      (["view_space", "scan_id"], ["observation", "registration_id"])]
    assert branches("RegistrationCreate") == [(["observation"], ["scan_id"]), (["scan_id"], ["observation"])]
    assert branches("PriorCreate") == [(["points"], ["scan_id"]), (["scan_id"], ["points"])]
    assert branches("NBVCreate") == [(["view_space", "observation"], ["scan_id"]),
                                     (["view_space", "scan_id"], ["observation"])]
    for name in ("CloudCreate", "ViewSpaceCreate", "PlanCreate", "RegistrationCreate", "PriorCreate", "NBVCreate"):
        for branch in schemas[name]["oneOf"]:
            assert branch["type"] == "object" and branch["additionalProperties"] is False, name
    assert schemas["CloudCreate"]["oneOf"][0]["properties"]["points"]["minItems"] == 1
    assert schemas["ViewSpaceCreate"]["oneOf"][1]["properties"]["views"]["minItems"] == 1
    assert schemas["ViewCreate"]["properties"]["orientation"]["not"] == {"items": {"minimum": -1e-9, "maximum": 1e-9}}


@pytest.mark.parametrize("orientation, status, code", [
    ([0, 0, 0, 0], 422, "validation_error"), ([1e-10, 0, -1e-10, 0], 422, "validation_error"),
    ([2e-9, 0, 0, 0], 422, "invalid_orientation"), ([0, 0, 0, 1.0009], 200, None), ([0, 0, 0, 1], 200, None)])
def test_the_quaternion_rule_is_the_schema_rule_then_the_unit_norm(server, orientation, status, code):
    # the schema states "not zero"; the unit norm (within 1e-3) is the library's semantic check
    views = [{"id": "a", "position": [0.4, 0, 0], "orientation": [0, 0, 0, 1]},
             {"id": "b", "position": [0, 0.4, 0], "orientation": orientation}]
    with server.client() as c:
        r = c.post("/v1/path", json={"views": views})
    assert (r.status_code, r.json().get("code")) == (status, code), r.text
    if code == "validation_error":
        assert r.json()["details"][0]["loc"] == ["body", "views", 1, "orientation"]


@pytest.mark.parametrize("body", [
    {"views": [{"id": "a", "position": [0.4, 0, 0], "orientation": [0, 0, 0, 1]}] * 2},
    {"views": [{"id": "a", "position": [0.4, 0, 0], "orientation": [0, 0, 0, 1]}], "start": "b"},
])
def test_rules_a_schema_cannot_state_are_semantic_errors(server, body):
    with server.client() as c:
        r = c.post("/v1/path", json=body)
    assert r.status_code == 422 and r.json()["code"] == "invalid_views"


def test_a_plan_with_every_view_visited_is_201_with_no_views(server, plant_id):
    from tpvp.viewspace import by_name

    every = [v.id for v in by_name("hemisphere", n=8)]
    with server.client() as c:
        c.put(f"/v1/plants/{plant_id}/prior", **_npy(300))
        reg = c.post(f"/v1/plants/{plant_id}/register", json={"observation": {"points": cloud(60, 1).tolist()}})
        assert reg.status_code == 201, reg.text
        plan = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"preset": "hemisphere", "n": 8}, "registration_id": reg.json()["id"], "visited": every})
    assert plan.status_code == 201, plan.text
    body = plan.json()
    assert (body["views"], body["solver_status"], "nothing_to_plan" in body["flags"]) == ([], "trivial", True)
    described = httpx.get(server.url + "/openapi.json").json()["components"]["schemas"]["PlanPublic"]
    assert "nothing_to_plan" in described["properties"]["views"]["description"]
