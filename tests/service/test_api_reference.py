"""docs/api.md is the OpenAPI document rendered: every operation and every body, field by field."""

from __future__ import annotations

import json
from pathlib import Path

from tpvp_service.reference import limits, render_reference, render_schema, type_name

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "openapi" / "openapi.json"
PAGE = ROOT / "docs" / "api.md"


def test_checked_in_reference_matches_the_document():
    assert PAGE.read_text() == render_reference(json.loads(DOC.read_text())), \
        "docs/api.md drifted from openapi/openapi.json: run `make openapi`"


def test_every_operation_and_every_schema_has_its_section():
    document = json.loads(DOC.read_text())
    page = PAGE.read_text()
    for path, item in document["paths"].items():
        for method in item:
            assert f"### {method.upper()} `{path}`" in page
    for name in document["components"]["schemas"]:
        assert f"\n### {name}\n" in page


def test_types_and_limits_read_as_written():
    assert type_name({"$ref": "#/components/schemas/ViewCreate"}) == "[ViewCreate](#viewcreate)"
    assert type_name({"type": "array", "items": {"type": "number"}}) == "array of number"
    assert type_name({"anyOf": [{"type": "string"}, {"type": "null"}]}) == "string or null"
    assert type_name({"enum": ["a", "b"]}) == 'one of `"a"`, `"b"`'
    assert limits({"type": "integer", "minimum": 1, "maximum": 200}) == ">= 1; <= 200"
    assert limits({"anyOf": [{"type": "string", "maxLength": 8}, {"type": "null"}]}) == "at most 8 characters"
    assert limits({"type": "array", "maxItems": 3, "items": {"type": "string", "pattern": "^x$"}}) == \
        "at most 3 items; each matches `^x$`"


def test_a_schema_renders_its_fields_required_defaults_and_exclusive_choice():
    schema = {"description": "A body.", "required": ["a"],
              "properties": {"a": {"type": "integer", "minimum": 0, "description": "first | only"},
                             "b": {"type": "boolean", "default": False}, "c": {"type": "string"}},
              "oneOf": [{"required": ["b"]}, {"required": ["c"]}]}
    text = render_schema("Body", schema)
    assert "| `a` | integer | yes | >= 0 |  | first \\| only |" in text
    assert "| `b` | boolean |  |  | `false` |  |" in text
    assert "Exactly one of: `b`; `c`." in text


def test_a_body_of_exclusive_branches_renders_one_table_and_the_choice():
    branch = {"a": {"type": "integer"}}
    schema = {"oneOf": [{"properties": {**branch, "x": {"type": "string"}}, "required": ["a", "x"]},
                        {"properties": {**branch, "y": {"type": "string"}}, "required": ["a", "y"]}]}
    text = render_schema("Body", schema)
    assert "| `a` | integer | yes |" in text and "| `x` | string |  |" in text and "| `y` | string |  |" in text
    assert "Exactly one of: `x`; `y`." in text
