"""Tenant isolation over every route and method of the served contract: another tenant's key
never reads, changes or learns of a plant. The operations come from the OpenAPI document, so a
new route is covered (or fails here until it has a request body below)."""

from __future__ import annotations

import httpx
import pytest

from tpvp.data.readers import encode_cloud

from scan_testlib import CAMERA, frame_body, render, ring
from service_testlib import cloud

pytestmark = pytest.mark.slow

OBS = {"points": cloud(60, 1).tolist()}
VIEW_SPACE = {"preset": "hemisphere", "n": 8}
POSE = ring(1)[0]
FRAME = frame_body(render(*POSE), *POSE)

#: A well-formed body for every operation that takes one (by operation id).
BODIES = {
    "plants-put_prior": {"content": encode_cloud(cloud(300, 5), "npy"), "headers": {"Content-Type": "application/x-npy"}},
    "registrations-register": {"json": {"observation": OBS}},
    "plans-plan": {"json": {"view_space": VIEW_SPACE, "observation": OBS}},
    "plans-next_best_view": {"json": {"view_space": VIEW_SPACE, "observation": OBS}},
    "path-plan_path": {"json": {"views": [{"id": "a", "position": [0.4, 0, 0], "orientation": [0, 0, 0, 1]}]}},
    "rows-plan_row": {"json": {"plants": [{"id": "isolated"}], "observation": OBS, "view_space": VIEW_SPACE}},
    "rows-row_next_best_view": {"json": {"plants": [{"id": "isolated"}], "observation": OBS, "view_space": VIEW_SPACE}},
    "scans-create_scan": {"json": {"camera": CAMERA}},
    "scans-add_frame": {"json": FRAME},
    "scans-add_frames": {"json": {"frames": [FRAME]}},
}

#: What another tenant gets on tenant a's plant: 404, as for a plant that does not exist, except
#: where the route works without any plant of its own.
NOT_PLANT_BOUND = {
    "plants-put_prior": 201,  # creates tenant b's own plant of that id
    "path-plan_path": 200,  # no plant involved
    "plants-list_plants": 200,  # lists tenant b's plants only
    "rows-list_row_plans": 200,  # lists tenant b's row plans only
    "scans-create_scan": 201,  # a scan of tenant b's own (the plant need not exist yet)
    "scans-list_scans": 200,  # lists tenant b's scans of that id only: none
}



def _unsigned(body):
    """An answer without the ``page_url`` links (every answer signs its own)."""
    if isinstance(body, dict):
        return {k: _unsigned(v) for k, v in body.items() if k != "page_url"}
    if isinstance(body, list):
        return [_unsigned(v) for v in body]
    return body

def _operations(doc: dict) -> list[tuple[str, str, dict]]:
    return [(method.upper(), path, op) for path, item in doc["paths"].items() if path.startswith("/v1")
            for method, op in item.items()]


@pytest.fixture(scope="module")
def owned(server):
    """Tenant a's plant with a prior, a registration and a plan."""
    plant = "isolated"
    with server.client("a") as a:
        r = a.put(f"/v1/plants/{plant}/prior", content=encode_cloud(cloud(300, 4), "npy"),
                  headers={"Content-Type": "application/x-npy"})
        assert r.status_code == 201, r.text
        reg = a.post(f"/v1/plants/{plant}/register", json={"observation": OBS})
        assert reg.status_code == 201, reg.text
        plan = a.post(f"/v1/plants/{plant}/plan", json={"view_space": VIEW_SPACE, "registration_id": reg.json()["id"]})
        assert plan.status_code == 201, plan.text
        row = a.post("/v1/rows/plan", **BODIES["rows-plan_row"])
        assert row.status_code == 201, row.text
        scan = a.post(f"/v1/plants/{plant}/scans", **BODIES["scans-create_scan"])
        assert scan.status_code == 201, scan.text
        before = {p: _unsigned(a.get(p).json()) for p in (f"/v1/plants/{plant}", f"/v1/plants/{plant}/prior/versions",
                                               f"/v1/plants/{plant}/registrations", f"/v1/plants/{plant}/plans",
                                               f"/v1/plants/{plant}/scans")}
        before["/v1/rows/plans"] = _unsigned(a.get("/v1/rows/plans").json())
    return {"plant_id": plant, "version": 1, "registration_id": reg.json()["id"], "plan_id": plan.json()["id"],
            "row_plan_id": row.json()["id"], "scan_id": scan.json()["id"], "before": before}


def test_every_operation_has_a_body_here(server):
    doc = httpx.get(server.url + "/openapi.json").json()
    missing = [op["operationId"] for _, _, op in _operations(doc) if "requestBody" in op and op["operationId"] not in BODIES]
    assert missing == []


def test_another_tenant_never_reaches_a_plant(server, owned):
    doc = httpx.get(server.url + "/openapi.json").json()
    # tenant b's own upload of the same plant id goes last: before it, b has no plant of that id
    operations = sorted(_operations(doc), key=lambda o: o[2]["operationId"] == "plants-put_prior")
    values = {k: v for k, v in owned.items() if k != "before"}
    with server.client("b") as b:
        for method, template, op in operations:
            r = b.request(method, template.format(**values), **BODIES.get(op["operationId"], {}))
            expected = NOT_PLANT_BOUND.get(op["operationId"], 404)
            assert r.status_code == expected, (method, template, r.status_code, r.text[:300])
            if expected == 404:
                assert r.json()["code"] in ("plant_not_found", "prior_version_not_found",
                                            "registration_not_found", "plan_not_found", "row_plan_not_found",
                                            "scan_not_found")
        assert len(operations) >= 17  # every /v1 operation of the document
        # b sees only its own plant of that id: version 1, none of a's registrations or plans
        mine = b.get(f"/v1/plants/{owned['plant_id']}").json()
        assert mine["latest_version"] == 1 and mine["latest_registration_id"] is None
        assert b.get(f"/v1/plants/{owned['plant_id']}/registrations").json()["count"] == 0
        assert b.get("/v1/rows/plans").json()["count"] == 0
        assert b.delete(f"/v1/plants/{owned['plant_id']}").status_code == 204
    with server.client("a") as a:  # tenant a's plant is exactly as it was
        for path, body in owned["before"].items():
            assert _unsigned(a.get(path).json()) == body, path
