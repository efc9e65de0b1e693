"""The SDK's requests against the checked-in OpenAPI document (``openapi/openapi.json``).

Every request an SDK method builds (``tpvp_client._ops``, with its optional arguments given) must
be an operation of the spec: its path and method, only query and header parameters the operation
declares, a body of a media type it accepts and, for JSON, a body its schema validates (the
request schemas forbid unknown fields, so a field the spec renames fails here), and an ``Accept``
it answers. Nothing is sent.
"""

from __future__ import annotations

import inspect
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from jsonschema import Draft202012Validator, ValidationError

import tpvp_client as tc
from tpvp_client import _ops
from tpvp_client._transport import RequestSpec

DOC = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"

#: (method, path template, query parameter) the SDK sends though the spec does not declare it, and why.
UNDECLARED: dict[tuple[str, str, str], str] = {}

#: Headers every request may carry besides the operation's own parameters.
_COMMON_HEADERS = {"content-type", "accept"}

OBS = np.random.default_rng(0).random((20, 3)) * 0.1
VIEWS = [tc.ViewPose(id="a", position=[0, 0, 1], orientation=[0, 0, 0, 1]),
         tc.ViewPose(id="b", position=[1, 0, 1], orientation=[0, 0, 0, 1])]
CAMERA = {"width": 160, "height": 120, "fx": 150.0, "fy": 150.0, "cx": 79.5, "cy": 59.5, "min_range": 0.1,
          "max_range": 1.0}
PNG = b"\x89PNG\r\n\x1a\n" + bytes(16)
DEPTH = np.full((4, 6), 0.5, dtype=np.float32)
POSE = {"position": [0.0, -0.3, 0.2], "orientation": [0.0, 0.0, 0.0, 1.0]}
ROW = tc.ViewSpaceSpec.row(width=0.8, height=(0.0, 0.5), margin=0.12, n=300, clearance=0.05, seed=3)
BOX = tc.ViewSpaceSpec.box((0, 0, 0.3), (0.6, 0.6, 0.4), n=50, yaw_deg=10.0, bands=[("low", 0.0, 0.2)], seed=1)
SHELL = tc.ViewSpaceSpec.shell((0, 0, 0), 0.3, 0.5, n=40, min_elevation_deg=10.0)
SPACE = tc.ViewSpaceSpec.from_views(VIEWS, unreachable=["b"], costs={"a": 0.5})

#: SDK method -> requests it builds, with its optional arguments (the HTTP half of each method).
CASES: dict[str, list[Any]] = {
    "health": [_ops.health()],
    "ready": [_ops.ready()],
    "put_prior": [_ops.put_prior("p1", OBS, label="cycle 2", if_match='"v1-abc"'),
                  _ops.put_prior("p1", OBS, create_only=True),
                  _ops.put_prior("p1", scan_id="scan_1", label="cycle 2")],
    "get_plant": [_ops.get_plant("p1")],
    "list_plants": [_ops.list_plants(limit=10, offset=5)],
    "delete_plant": [_ops.delete_plant("p1", if_match='"v1-abc"')],
    "get_prior": [_ops.get_prior("p1"), _ops.get_prior("p1", 2)],
    "list_versions": [_ops.list_versions("p1", limit=10, offset=5)],
    "download_prior": [_ops.download_prior("p1", 2)],
    "register": [_ops.register("p1", OBS, prior_version=1, config={"inflation": {"radius": 0.01}},
                               idempotency_key="k"),
                 _ops.register("p1", scan_id="scan_1")],
    "get_registration": [_ops.get_registration("p1", "reg_1")],
    "list_registrations": [_ops.list_registrations("p1", limit=10, offset=5)],
    "download_approximation": [_ops.download_approximation("p1", "reg_1")],
    "plan": [_ops.plan("p1", VIEWS, registration_id="reg_1", visited=["a"], current_view="a", forbidden=["b"],
                       prior_version=1, config={"setcover": {"target_coverage": 0.99}}, include_path=True,
                       path_metric="sphere", camera="realsense_d405", idempotency_key="k"),
             _ops.plan("p1", tc.ViewSpaceSpec.preset("hemisphere", n=32, radius=0.4), observation=OBS,
                       camera=CAMERA),
             _ops.plan("p1", BOX, scan_id="scan_1"),
             _ops.plan("p1", SHELL, scan_id="scan_1"),
             _ops.plan("p1", SPACE, registration_id="reg_1")],
    "get_plan": [_ops.get_plan("p1", "plan_1")],
    "list_plans": [_ops.list_plans("p1", limit=10, offset=5)],
    "page_url": [_ops.page_url("p1", plan_id="plan_1"), _ops.page_url("p1", registration_id="reg_1")],
    "save_page": [_ops.save_page("p1", "page.html", plan_id="plan_1"),
                  _ops.save_page("p1", "page.html", registration_id="reg_1")],
    "nbv": [_ops.nbv("p1", OBS, VIEWS, visited=["a"], forbidden=["b"], method="information_gain", camera=CAMERA,
                     plant_scale=0.5),
            _ops.nbv("p1", view_space=tc.ViewSpaceSpec.preset("sphere"), scan_id="scan_1")],
    "path": [_ops.path(VIEWS, start="a", metric="sphere", center=(0, 0, 0.1), radius=0.4), _ops.path(VIEWS)],
    "create_scan": [_ops.create_scan("p1", camera=CAMERA, label="cycle 2", depth_scale=0.0005,
                                     fusion={"voxel_size": 0.002}),
                    _ops.create_scan("p1", camera="paper"), _ops.create_scan("p1")],
    "add_frame": [_ops.add_frame("p1", "scan_1", PNG, **POSE, view_id="v1", depth_scale=0.001),
                  _ops.add_frame("p1", "scan_1", DEPTH, **POSE, view_id="v1", camera=CAMERA)],
    "add_frames": _ops.add_frames("p1", "scan_1", [tc.FrameIn(DEPTH, **POSE, view_id="v1", depth_scale=0.001),
                                                   tc.FrameIn(PNG, **POSE, camera="paper")]),
    "get_scan": [_ops.get_scan("p1", "scan_1")],
    "list_scans": [_ops.list_scans("p1", limit=10, offset=5)],
    "fuse_scan": [_ops.fuse_scan("p1", "scan_1")],
    "download_scan_model": [_ops.download_scan_model("p1", "scan_1")],
    "download_scan_mesh": [_ops.download_scan_mesh("p1", "scan_1")],
    "plan_row": [_ops.plan_row(["a", ("b", (0.24, 0.0, 0.0))], OBS, ROW, visited=["v1"], current_view="v1",
                               forbidden=["v2"], config={"setcover": {"time_limit": 5}}, target_coverage=0.99,
                               split_distance=0.03, overlap_distance=0.004, monotone=True, camera="paper",
                               idempotency_key="k"),
                 _ops.plan_row([{"id": "a", "position": [0, 0, 0]}], OBS, tc.ViewSpaceSpec.preset("hemisphere"))],
    "row_nbv": [_ops.row_nbv(["a", "b"], OBS, ROW, visited=["v1"], forbidden=["v2"], camera=CAMERA)],
    "get_row_plan": [_ops.get_row_plan("rowplan_1")],
    "list_row_plans": [_ops.list_row_plans(limit=10, offset=5)],
}


def _spec() -> dict[str, Any]:
    return json.loads(DOC.read_text())


def _operation(spec: dict, request: RequestSpec) -> tuple[str, dict]:
    """The path template and operation of the spec that ``request`` calls."""
    for template, operations in spec["paths"].items():
        if re.fullmatch(re.sub(r"\{[^/}]+\}", "[^/]+", template), request.path):
            operation = operations.get(request.method.lower())
            assert operation is not None, f"{request.method} {template}: no such operation in the spec"
            return template, operation
    raise AssertionError(f"{request.method} {request.path}: no path of the spec")


def _reasons(error: ValidationError) -> list[str]:
    """What a body's validation error comes to: its message, or for a ``oneOf`` (a body of one of
    several forms) the messages of the form it misses least."""
    if not error.context:
        return [f"{'.'.join(map(str, error.absolute_path)) or '(top)'}: {error.message[:200]}"]
    branches: dict[Any, list[ValidationError]] = {}
    for sub in error.context:
        branches.setdefault(sub.relative_schema_path[0], []).append(sub)
    return min(([r for sub in subs for r in _reasons(sub)] for subs in branches.values()), key=len)


def problems(spec: dict, request: RequestSpec) -> list[str]:
    """How ``request`` is not a request the spec describes."""
    template, operation = _operation(spec, request)
    where = f"{request.method} {template}"
    declared = {(p["in"], p["name"].lower()) for p in operation.get("parameters", [])}
    out = [f"{where}: query parameter {name!r} not declared" for name in (request.params or {})
           if ("query", name) not in declared and (request.method, template, name) not in UNDECLARED]
    headers = {name.lower() for name in request.headers} | ({"idempotency-key"} if request.idempotency_key else set())
    out += [f"{where}: header {name!r} not declared" for name in sorted(headers - _COMMON_HEADERS)
            if ("header", name) not in {(i, n.lower()) for i, n in declared}]
    body = operation.get("requestBody", {}).get("content", {})
    if request.content is not None:
        media = request.headers.get("Content-Type")
        if media not in body:
            out.append(f"{where}: body of {media} not accepted (only {sorted(body)})")
    elif request.json is not None:
        if "application/json" not in body:
            out.append(f"{where}: no JSON body accepted")
        else:
            schema = {**body["application/json"]["schema"], "components": spec["components"]}
            for error in Draft202012Validator(schema).iter_errors(request.json):
                out += [f"{where}: body {reason}" for reason in _reasons(error)]
    elif operation.get("requestBody", {}).get("required"):
        out.append(f"{where}: the body is required")
    accept = request.headers.get("Accept")
    answers = {media for status, r in operation["responses"].items() if status.startswith("2")
               for media in r.get("content", {})}
    if accept is not None and accept not in answers:
        out.append(f"{where}: Accept {accept} is not an answer (only {sorted(answers)})")
    return out


@pytest.mark.parametrize("method", sorted(CASES))
def test_requests_are_operations_of_the_spec(method):
    spec = _spec()
    assert [p for op in CASES[method] for p in problems(spec, op.spec)] == []


def test_every_sdk_method_has_a_case():
    methods = {name for name, _ in inspect.getmembers(tc.Client, inspect.isfunction) if not name.startswith("_")}
    assert methods - {"close"} == set(CASES)


def test_a_field_renamed_in_the_spec_is_a_problem():
    """The check can fail: a request schema whose field is renamed refuses the SDK's body."""
    spec = _spec()
    request = CASES["path"][0].spec
    assert problems(spec, request) == []
    fields = spec["components"]["schemas"]["PathCreate"]["properties"]
    fields["origin"] = fields.pop("start")
    assert problems(spec, request) == [
        "POST /v1/path: body (top): Additional properties are not allowed ('start' was unexpected)"]


def test_undeclared_parameters_and_media_types_are_problems():
    spec = _spec()
    assert problems(spec, RequestSpec("GET", "/v1/plants", params={"page": 2})) == [
        "GET /v1/plants: query parameter 'page' not declared"]
    assert problems(spec, RequestSpec("POST", "/v1/path", content=b"x", headers={"Content-Type": "text/csv"})) == [
        "POST /v1/path: body of text/csv not accepted (only ['application/json'])"]
    assert problems(spec, RequestSpec("GET", "/v1/plants/p1", headers={"If-Match": '"x"'})) == [
        "GET /v1/plants/{plant_id}: header 'if-match' not declared"]
