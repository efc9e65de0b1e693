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
