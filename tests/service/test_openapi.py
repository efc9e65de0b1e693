"""The checked-in OpenAPI document matches the app, and every route declares its errors."""

from __future__ import annotations

import json
from pathlib import Path

from tpvp_service.cli import render_openapi

DOC = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


def test_checked_in_openapi_matches_app():
    assert DOC.exists(), "run `tpvp openapi` to write openapi/openapi.json"
    assert json.loads(DOC.read_text()) == json.loads(render_openapi()), \
        "openapi/openapi.json drifted from the app: run `tpvp openapi`"


def test_every_v1_route_declares_auth_and_validation_errors():
    doc = json.loads(render_openapi())
    for path, ops in doc["paths"].items():
        if not path.startswith("/v1"):
            continue
        for method, op in ops.items():
            assert {"401", "422"} <= set(op["responses"]), f"{method.upper()} {path}"
            assert op["responses"]["401"]["content"]["application/json"]["schema"]["$ref"].endswith("/ErrorPublic")
            assert op.get("security"), f"{method.upper()} {path} has no security requirement"


def test_operation_ids_are_stable_and_unique():
    doc = json.loads(render_openapi())
    ids = [op["operationId"] for ops in doc["paths"].values() for op in ops.values()]
    assert len(ids) == len(set(ids))
    assert "plants-put_prior" in ids and "plans-plan" in ids and "path-plan_path" in ids


def test_checked_in_openapi_is_a_valid_openapi_document():
    from openapi_spec_validator import validate

    validate(json.loads(DOC.read_text()))  # raises, naming the first problem


def _json_bodies(doc: dict):
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            where = f"{method.upper()} {path}"
            media = op.get("requestBody", {}).get("content", {}).get("application/json")
            if media is not None:
                yield f"{where} request", media["schema"]
            for status, response in op["responses"].items():
                media = response.get("content", {}).get("application/json")
                if media is not None:
                    yield f"{where} {status}", media["schema"]


def test_every_json_body_is_a_named_schema():
    doc = json.loads(render_openapi())
    names = set(doc["components"]["schemas"])
    bodies = dict(_json_bodies(doc))
    assert "POST /v1/plants/{plant_id}/register request" in bodies and "PUT /v1/plants/{plant_id}/prior request" in bodies
    for where, schema in bodies.items():
        assert set(schema) == {"$ref"}, where
        assert schema["$ref"].removeprefix("#/components/schemas/") in names, where


def test_downloads_declare_binary_first_and_their_json_answer_typed():
    doc = json.loads(render_openapi())
    for path in ("/v1/plants/{plant_id}/prior/versions/{version}/cloud", "/v1/plants/{plant_id}/scans/{scan_id}/model",
                 "/v1/plants/{plant_id}/registrations/{registration_id}/approximation"):
        content = doc["paths"][path]["get"]["responses"]["200"]["content"]
        assert list(content) == ["application/x-npy", "application/x-ply", "application/x-pcd", "application/json"], path
        assert content["application/json"]["schema"] == {"$ref": "#/components/schemas/PointsPublic"}, path
        assert content["application/x-npy"]["schema"] == {"type": "string", "format": "binary"}, path


def _schemas(doc: dict, name: str) -> list[dict]:
    """The object schemas of component ``name``: itself, or each branch of its ``oneOf``."""
    schema = doc["components"]["schemas"][name]
    return schema.get("oneOf", [schema])


def _bound(field: dict) -> int:
    (branch,) = [b for b in field.get("anyOf", [field]) if b.get("type") != "null"]
    return branch["maxItems"] if branch["type"] == "array" else branch["maximum"]


def test_limits_of_the_document_are_the_settings():
    from tpvp_service.cli import openapi_document
    from tpvp_service.core.config import Settings
    from tpvp_service.models import SETTING_BOUND

    default = openapi_document(Settings())
    doc = openapi_document(Settings(max_views=300, max_json_points=50, max_points=40, max_row_plants=3))
    assert SETTING_BOUND not in json.dumps(doc)
    for documented, views, points in ((default, 2000, 100_000), (doc, 300, 40)):
        by_preset, by_views, by_builder = _schemas(documented, "ViewSpaceCreate")
        assert _bound(by_preset["properties"]["n"]) == views
        assert _bound(by_views["properties"]["views"]) == views
        for builder in ("BoxBuilderCreate", "ShellBuilderCreate", "RowViewSpaceCreate"):
            assert _bound(documented["components"]["schemas"][builder]["properties"]["n"]) == views
        assert _bound(documented["components"]["schemas"]["PathCreate"]["properties"]["views"]) == views
        assert _bound(_schemas(documented, "CloudCreate")[0]["properties"]["points"]) == points
        assert _bound(_schemas(documented, "PriorCreate")[0]["properties"]["points"]) == points
    assert _bound(_schemas(default, "RowPlanCreate")[0]["properties"]["plants"]) == 16
    assert _bound(_schemas(doc, "RowPlanCreate")[0]["properties"]["plants"]) == 3


def test_exactly_one_bodies_are_exclusive_branches_without_not():
    doc = json.loads(render_openapi())
    assert '"not"' not in json.dumps({k: v for k, v in doc["components"]["schemas"].items() if k != "ViewCreate"})
    by_registration, by_observation, by_scan = _schemas(doc, "PlanCreate")
    assert [b["title"] for b in (by_registration, by_observation, by_scan)] == [
        "PlanCreateByRegistrationId", "PlanCreateByObservation", "PlanCreateByScanId"]
    assert all(b["additionalProperties"] is False for b in (by_registration, by_observation, by_scan))
    assert "registration_id" in by_registration["required"] and {"observation", "scan_id"}.isdisjoint(by_registration["properties"])
    by_points, by_data = _schemas(doc, "CloudCreate")
    assert by_data["required"] == ["data", "format"] and "data" not in by_points["properties"]
    assert "format" in by_points["properties"]  # ignored with points, as the server does


BASE64_SAMPLES = ["QQ==", "QUI=", "QUJD", "QUJDRA==", "+/+/", "AB==", "A", "AB", "ABC", "AB=", "A===", "====",
                  "QQ==QQ==", "QU JD", "QUJD\n", "QUJ*", "QUJD=", "QUJD===", "QUI==", "QQ===", "QUJ=D", "-_-_",
                  "QUJDRA", "=", "QUJDRA==="]


def test_base64_rule_of_the_document_is_the_servers_decoder():
    import base64
    import binascii
    import re

    from tpvp_service.models import BASE64_PATTERN

    doc = json.loads(render_openapi())
    data = _schemas(doc, "CloudCreate")[1]["properties"]["data"]
    depth = doc["components"]["schemas"]["FrameCreate"]["properties"]["depth"]
    for field in (data, depth):
        assert (field["format"], field["contentEncoding"], field["pattern"]) == ("byte", "base64", BASE64_PATTERN)
    samples = BASE64_SAMPLES + [base64.b64encode(bytes(range(n))).decode() for n in range(1, 12)]
    for text in samples:
        try:
            base64.b64decode(text, validate=True)
            decodes = True
        except (binascii.Error, ValueError):
            decodes = False
        assert (re.fullmatch(BASE64_PATTERN, text) is not None) == decodes, text
