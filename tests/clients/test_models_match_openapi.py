"""The SDK's result models against the checked-in OpenAPI document (``openapi/openapi.json``).

The SDK keeps its own models (it never imports the server's code), so nothing but this test
stops them drifting from the wire. Each model's JSON schema, as pydantic writes it, is held
against the spec's schema of the same wire shape: the same fields, the same required ones, the
same types (enums and constants, nullable, item and value types, nested models) and the same
defaults. Titles and descriptions are prose; array lengths (a box corner's three numbers) are the
server's to keep. Every schema a response of the spec can carry needs an SDK counterpart, or a
line in :data:`NOT_MODELLED` saying why not; a field the SDK leaves out needs one in
:data:`LEFT_OUT`.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from tpvp_client import models as m

DOC = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"

#: SDK type -> the spec schema it reads.
COUNTERPARTS: dict[Any, str] = {
    m.BoundingBox: "BoundingBox",
    m.PriorVersion: "PriorVersionPublic",
    m.Page[m.PriorVersion]: "PriorVersionsPublic",
    m.Plant: "PlantPublic",
    m.Page[m.Plant]: "PlantsPublic",
    m.ViewPose: "ViewPublic",
    m.Registration: "RegistrationPublic",
    m.Page[m.Registration]: "RegistrationsPublic",
    m.PathLeg: "PathLegPublic",
    m.ArmView: "ArmViewPublic",
    m.ArmLeg: "ArmLegPublic",
    m.ArmReach: "ArmReachPublic",
    m.ArmRoute: "ArmPublic",
    m.PathPlan: "PathPublic",
    m.Plan: "PlanPublic",
    m.Page[m.Plan]: "PlansPublic",
    m.NBV: "NBVPublic",
    m.Health: "HealthPublic",
    m.Ready: "ReadyPublic",
    m.RowPlanPlant: "RowPlantPublic",
    m.RowPlan: "RowPlanPublic",
    m.Page[m.RowPlan]: "RowPlansPublic",
    m.RowNBV: "RowNBVPublic",
    m.ScanCamera: "CameraPublic",
    m.FramePose: "FramePosePublic",
    m.Frame: "FramePublic",
    m.Page[m.Frame]: "FramesPublic",
    m.FrameFusion: "FrameFusionPublic",
    m.PoseCorrection: "CorrectionPublic",
    m.Fusion: "FusionPublic",
    m.Scan: "ScanPublic",
    m.Page[m.Scan]: "ScansPublic",
}

#: Response schemas of the spec with no SDK model, and why.
NOT_MODELLED: dict[str, str] = {
    "ErrorPublic": "an error body: the transport raises it as an APIStatusError (code, message)",
    "PointsPublic": "the JSON form of a cloud download; the SDK asks for .npy and returns an array",
}

#: (spec schema, field) the SDK model leaves out, and why (none at present).
LEFT_OUT: dict[tuple[str, str], str] = {}

#: Keywords that carry no wire type: prose, and lengths the server keeps.
_UNTYPED = {"title", "description", "examples", "minItems", "maxItems"}


def _spec() -> dict[str, Any]:
    return json.loads(DOC.read_text())


def _sdk_schemas() -> tuple[dict[str, dict], dict[str, str]]:
    """Pydantic's JSON schema of every SDK model (nested ones included), and each one's spec name."""
    models = [cls for cls in COUNTERPARTS if isinstance(cls, type) and issubclass(cls, BaseModel)]
    refs, doc = models_json_schema([(cls, "validation") for cls in models], ref_template="#/$defs/{model}")
    names = {cls.__name__: COUNTERPARTS[cls] for cls in COUNTERPARTS if cls not in models}  # TypedDicts
    names.update({refs[(cls, "validation")]["$ref"].removeprefix("#/$defs/"): COUNTERPARTS[cls] for cls in models})
    return doc["$defs"], names


def _shape(schema: Any, names: dict[str, str] | None = None) -> Any:
    """``schema`` reduced to its wire type: untyped keywords dropped, a null default dropped (a
    nullable field left out reads as null), references by spec name (``names`` maps SDK ones)."""
    if isinstance(schema, list):
        return [_shape(s, names) for s in schema]
    if not isinstance(schema, dict):
        return schema
    out = {}
    for key, value in schema.items():
        if key in _UNTYPED or (key == "default" and value is None):
            continue
        if key == "$ref":
            name = value.rsplit("/", 1)[-1]
            value = name if names is None else names.get(name, f"<SDK {name}: no counterpart>")
        out[key] = _shape(value, names)
    return out


def differences(sdk: dict, spec: dict, spec_name: str, names: dict[str, str]) -> list[str]:
    """How the SDK's object schema ``sdk`` reads the spec's ``spec`` (named ``spec_name``) otherwise."""
    left_out = {field for (schema, field) in LEFT_OUT if schema == spec_name}
    ours, theirs = sdk.get("properties", {}), spec.get("properties", {})
    out = [f"{spec_name}.{f}: not in the SDK model" for f in sorted(set(theirs) - set(ours) - left_out)]
    out += [f"{spec_name}.{f}: in the SDK model, not in the spec" for f in sorted(set(ours) - set(theirs))]
    for field in sorted(set(ours) & set(theirs)):
        mine, wire = (json.dumps(s, sort_keys=True) for s in (_shape(ours[field], names), _shape(theirs[field])))
        if mine != wire:
            out.append(f"{spec_name}.{field}: SDK {mine} != spec {wire}")
    required = (set(spec.get("required", [])) - left_out) ^ set(sdk.get("required", []))
    out += [f"{spec_name}.{f}: required in {'the spec' if f in spec.get('required', []) else 'the SDK'} only"
            for f in sorted(required)]
    return out


def _response_schemas(spec: dict) -> set[str]:
    """Every component schema a response body can carry, nested ones included."""
    found: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            ref = node.get("$ref", "")
            name = ref.removeprefix("#/components/schemas/")
            if ref and name not in found:
                found.add(name)
                walk(spec["components"]["schemas"][name])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk([op["responses"] for ops in spec["paths"].values() for op in ops.values()])
    return found


_SDK, _NAMES = _sdk_schemas()


@pytest.mark.parametrize("sdk_name", sorted(_SDK))
def test_model_matches_its_spec_schema(sdk_name):
    spec_name = _NAMES.get(sdk_name)
    assert spec_name is not None, f"SDK model {sdk_name} has no entry in COUNTERPARTS"
    schemas = _spec()["components"]["schemas"]
    assert spec_name in schemas, f"{spec_name} (the spec schema of {sdk_name}) is not in {DOC.name}"
    assert differences(_SDK[sdk_name], schemas[spec_name], spec_name, _NAMES) == []


def test_every_sdk_model_is_checked():
    public = {name for name in m.__all__ if isinstance(getattr(m, name), type)
              and issubclass(getattr(m, name), BaseModel) and name != "Page"}
    assert public - {cls.__name__ for cls in COUNTERPARTS} == set()
    assert m.PoseCorrection in COUNTERPARTS


def test_every_response_schema_has_an_sdk_model():
    spec = _spec()
    modelled = set(COUNTERPARTS.values())
    assert _response_schemas(spec) - modelled - set(NOT_MODELLED) == set()
    assert set(NOT_MODELLED) <= _response_schemas(spec), "NOT_MODELLED names a schema no response carries"
    assert not modelled & set(NOT_MODELLED)
    for schema, field in LEFT_OUT:
        assert field in spec["components"]["schemas"][schema]["properties"], f"LEFT_OUT: {schema}.{field} is gone"


def test_a_field_added_to_or_renamed_in_the_spec_is_a_difference():
    """The check can fail: a changed copy of the spec's ``PriorVersionPublic`` differs."""
    spec = _spec()["components"]["schemas"]["PriorVersionPublic"]
    sdk = _SDK["PriorVersion"]
    assert differences(sdk, spec, "PriorVersionPublic", _NAMES) == []

    added = copy.deepcopy(spec)
    added["properties"]["colour"] = {"type": "string"}
    assert differences(sdk, added, "PriorVersionPublic", _NAMES) == ["PriorVersionPublic.colour: not in the SDK model"]

    renamed = copy.deepcopy(spec)
    renamed["properties"]["tag"] = renamed["properties"].pop("etag")
    renamed["required"] = ["tag" if f == "etag" else f for f in renamed["required"]]
    assert differences(sdk, renamed, "PriorVersionPublic", _NAMES) == [
        "PriorVersionPublic.tag: not in the SDK model", "PriorVersionPublic.etag: in the SDK model, not in the spec",
        "PriorVersionPublic.etag: required in the SDK only", "PriorVersionPublic.tag: required in the spec only"]

    retyped = copy.deepcopy(spec)
    retyped["properties"]["label"] = {"type": "string"}
    retyped["properties"]["bbox"] = {"$ref": "#/components/schemas/ViewPublic"}
    assert [d.split(":")[0] for d in differences(sdk, retyped, "PriorVersionPublic", _NAMES)] == [
        "PriorVersionPublic.bbox", "PriorVersionPublic.label"]

    optional = copy.deepcopy(spec)
    optional["required"].remove("cloud_url")
    assert differences(sdk, optional, "PriorVersionPublic", _NAMES) == [
        "PriorVersionPublic.cloud_url: required in the SDK only"]


def test_enums_and_defaults_are_compared():
    schemas = _spec()["components"]["schemas"]
    ready = copy.deepcopy(schemas["ReadyPublic"])
    ready["properties"]["status"]["enum"].append("draining")
    ready["properties"]["blob_store"]["default"] = True
    assert [d.split(":")[0] for d in differences(_SDK["Ready"], ready, "ReadyPublic", _NAMES)] == [
        "ReadyPublic.blob_store", "ReadyPublic.status"]
