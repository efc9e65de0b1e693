"""A robot arm on ``POST /v1/path`` and on a plan, over HTTP, against the library on the same inputs."""

from __future__ import annotations

import numpy as np
import pytest

from tpvp.arm import arm_available

if arm_available():
    pytest.skip(arm_available(), allow_module_level=True)

from tpvp.data.readers import encode_cloud  # noqa: E402

from service_testlib import ready  # noqa: E402

NPY = {"Content-Type": "application/x-npy"}
#: The UR5 preset (base 0.55 m from the views' aim), no table, options the tests can repeat exactly.
ROBOT = {"robot": {"preset": "ur5_table"}, "table": False, "options": {"deterministic": True}}
AIM = np.array([0.0, 0.0, 0.2])


def arm_views(n: int = 6) -> list[dict]:
    """``n`` views 0.3 m around ``AIM`` on the arm's side, looking at it."""
    from tpvp.viewspace import look_at

    out = []
    for k, angle in enumerate(np.linspace(-0.8, 0.8, n)):
        position = AIM + 0.3 * np.array([-np.cos(angle), np.sin(angle), 0.3])
        out.append({"id": f"a{k}", "position": position.tolist(), "orientation": look_at(position, AIM).tolist()})
    return out


def test_path_with_a_robot_matches_the_library(server):
    from tpvp.arm.plan import ArmRequest
    from tpvp.handlers.paths import arm_path
    from tpvp.viewspace import views_of_poses

    vs = arm_views()
    with server.client() as c:
        r = c.post("/v1/path", json={"views": vs, "start": "a0", "center": AIM.tolist(), "robot": ROBOT})
    assert r.status_code == 200, r.text
    body = r.json()
    lib = arm_path(views_of_poses([(v["id"], v["position"], v["orientation"]) for v in vs]),
                   ArmRequest.model_validate(ROBOT), start="a0", center=AIM.tolist()).summary()
    assert body["metric"] == "joint_time" and body["order"][0] == "a0"
    assert sorted(body["order"]) == sorted(v["id"] for v in vs)
    assert body["order"] == lib["order"]
    assert body["total_cost"] == pytest.approx(lib["total_cost"], rel=1e-9)
    arm = body["arm"]
    assert [v["id"] for v in arm["views"]] == body["order"][1:]
    assert arm["joint_names"][0] == "shoulder_pan_joint" and len(arm["views"][0]["configuration"]) == 6
    arrivals = [v["arrival_s"] for v in arm["views"]]
    assert arrivals == sorted(arrivals) and arrivals[-1] == pytest.approx(arm["total_seconds"])
    assert arm["reachability"]["counts"]["reachable"] == len(vs)


@pytest.mark.parametrize("patch,status,code,words", [
    ({"views": arm_views(3) + [{"id": "far", "position": [3.0, 0.0, 0.3], "orientation": [0, 0, 0, 1]}]},
     422, "unreachable_views", "far"),
    ({"robot": {**ROBOT, "robot": {"preset": "ur7"}}}, 422, "invalid_robot", "unknown robot preset"),
    ({"robot": {**ROBOT, "robot": {"preset": "ur5_table", "mount": {"orientation": [0, 0, 0, 2]}}}},
     422, "invalid_robot", "not a rigid transform"),
    ({"robot": {**ROBOT, "robot": {"urdf": "<robot name='x'><link"}}}, 422, "invalid_robot", "urdf does not parse"),
    ({"robot": {**ROBOT, "robot": {"urdf": "/etc/passwd"}}}, 422, "invalid_robot", "not a path on the server"),
    ({"robot": {**ROBOT, "robot": {"preset": "ur5_rail", "rail": {"lower": 1.0, "upper": 0.0}}}}, 422,
     "invalid_robot", "must be below upper"),
    ({"robot": {"table": False}}, 422, "invalid_robot", "robot.robot: Field required"),
])
def test_path_with_a_bad_robot_is_a_clear_error(server, patch, status, code, words):
    body = {"views": arm_views(3), "center": AIM.tolist(), "robot": ROBOT, **patch}
    with server.client() as c:
        r = c.post("/v1/path", json=body)
    assert r.status_code == status, r.text
    assert r.json()["code"] == code
    assert words in r.json()["message"]


@pytest.mark.slow
def test_a_plan_for_a_robot_holds_only_reachable_views_in_its_route_order(server, plant_id):
    from tpvp_service.bench import _case

    pair, space, observation = _case("hemisphere")
    bottom = float(pair.prior[:, 2].min())
    robot = {"robot": {"preset": "ur5_table", "base": {"position": [-0.55, 0.0, bottom]}},
             "options": {"deterministic": True}}
    ready(server)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(pair.prior, "npy"),
                     headers=NPY).status_code == 201
        observation_body = {"data": __import__("base64").b64encode(encode_cloud(observation, "npy")).decode(),
                            "format": "npy"}
        r = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"preset": "hemisphere"}, "visited": ["17", "8"], "observation": observation_body,
            "robot": robot})
        assert r.status_code == 201, r.text
        plan = r.json()
        stored = c.get(f"/v1/plants/{plant_id}/plans/{plan['id']}").json()
    arm = plan["arm"]
    ids = [v["id"] for v in plan["views"]]
    assert ids and [v["id"] for v in arm["views"]] == ids
    assert not set(ids) & set(arm["unreachable"])
    assert arm["reachability"]["counts"]["reachable"] + len(arm["unreachable"]) == 32
    assert stored["arm"] == arm


def test_a_urdf_sent_as_text_plans_as_its_preset(server):
    from tpvp.arm.robot import robot_data_dir

    urdf = (robot_data_dir() / "example-robot-data/robots/ur_description/urdf/ur5_robot.urdf").read_text()
    srdf = (robot_data_dir() / "example-robot-data/robots/ur_description/srdf/ur5.srdf").read_text()
    sent = {**ROBOT, "robot": {"urdf": urdf, "srdf": srdf, "base": {"position": [-0.55, 0.0, 0.0]},
                               "mount": {"position": [0.0, 0.0, 0.05]}}}
    vs = arm_views()
    with server.client() as c:
        preset = c.post("/v1/path", json={"views": vs, "start": "a0", "center": AIM.tolist(), "robot": ROBOT})
        text = c.post("/v1/path", json={"views": vs, "start": "a0", "center": AIM.tolist(), "robot": sent})
    assert preset.status_code == text.status_code == 200, text.text
    assert text.json()["order"] == preset.json()["order"]
    assert text.json()["total_cost"] == pytest.approx(preset.json()["total_cost"], rel=1e-12)
