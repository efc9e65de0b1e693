"""Store records -> wire models, and JSON bodies parsed by hand (routes with several body types)."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from ..core.config import Settings
from ..errors import validation_details, validation_error
from ..models import SETTING_BOUND, BoundingBox, FramePublic, FusionPublic, PlantPublic, PriorVersionPublic, ScanPublic
from ..storage import FrameRecord, PlantRecord, PriorVersionRecord, ScanRecord

M = TypeVar("M", bound=BaseModel)


def version_public(v: PriorVersionRecord) -> PriorVersionPublic:
    return PriorVersionPublic(
        plant_id=v.plant_id, version=v.version, etag=v.etag, point_count=v.point_count,
        bbox=BoundingBox(min=list(v.bbox_min), max=list(v.bbox_max)), sha256=v.sha256, label=v.label,
        created_at=v.created_at, cloud_url=f"/v1/plants/{v.plant_id}/prior/versions/{v.version}/cloud")


def plant_public(p: PlantRecord) -> PlantPublic:
    return PlantPublic(plant_id=p.plant_id, created_at=p.created_at, updated_at=p.updated_at,
                       latest_version=p.latest_version, prior=version_public(p.prior),
                       latest_registration_id=p.latest_registration_id, latest_plan_id=p.latest_plan_id)


def frame_public(f: FrameRecord) -> FramePublic:
    return FramePublic(index=f.index, **{k: f.meta[k] for k in ("view_id", "width", "height", "valid_pixels", "pose")})


def fusion_public(scan: ScanRecord) -> FusionPublic | None:
    """The scan's stored fusion (None before its first), ``stale`` when frames came after it."""
    if scan.fusion is None:
        return None
    base = f"/v1/plants/{scan.plant_id}/scans/{scan.id}"
    return FusionPublic.model_validate({**scan.fusion, "scan_id": scan.id, "stale": not scan.fusion_current,
                                        "model_url": f"{base}/model", "mesh_url": f"{base}/mesh"})


def scan_public(scan: ScanRecord) -> ScanPublic:
    return ScanPublic(id=scan.id, plant_id=scan.plant_id, label=scan.label, created_at=scan.created_at,
                      camera=scan.camera, depth_scale=scan.depth_scale, fusion_overrides=scan.fusion_config,
                      frame_count=scan.frame_count, frames=[frame_public(f) for f in scan.frames],
                      fusion=fusion_public(scan))


def parse_json(model: type[M], raw: bytes) -> M:
    """``model`` from a raw JSON body; refused as FastAPI's own bodies are (:func:`validation_error`)."""
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        raise validation_error(validation_details(exc.errors(), ("body",))) from None


def json_schema_of(model: type[BaseModel]) -> dict:
    """``model``'s JSON schema with references into ``#/components/schemas``."""
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    schema.pop("$defs", None)
    return schema


#: Models that routes declare by hand: request bodies parsed by hand (JSON or a binary body) and
#: the JSON answers of downloads that may also be binary. The OpenAPI document gets their schemas
#: in ``components/schemas`` (:func:`component_schemas`), the routes a reference.
HAND_PARSED_BODIES: list[type[BaseModel]] = []


def body_ref(model: type[BaseModel]) -> dict:
    """A ``$ref`` to ``model``'s schema in ``components/schemas`` (added by :func:`component_schemas`)."""
    if model not in HAND_PARSED_BODIES:
        HAND_PARSED_BODIES.append(model)
    return {"$ref": f"#/components/schemas/{model.__name__}"}


def component_schemas() -> dict[str, dict]:
    """The schemas of :data:`HAND_PARSED_BODIES` and of the models they refer to, by name."""
    out: dict[str, dict] = {}
    for model in HAND_PARSED_BODIES:
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.pop("$defs", {}))
        out[model.__name__] = schema
    return out


def setting_bounds(settings: Settings) -> dict[str, int]:
    """The value of every :data:`~tpvp_service.models.SETTING_BOUND` name under ``settings``: the
    limits the server checks (JSON points are bounded by both point limits)."""
    return {"max_views": settings.max_views, "max_row_plants": settings.max_row_plants,
            "max_json_points": min(settings.max_json_points, settings.max_points)}


def apply_settings(node: Any, bounds: dict[str, int]) -> None:
    """Replace, in place, the bound of every schema in ``node`` that names a setting
    (:data:`~tpvp_service.models.SETTING_BOUND`) by that setting's value in ``bounds``."""
    if isinstance(node, list):
        for item in node:
            apply_settings(item, bounds)
        return
    if not isinstance(node, dict):
        return
    setting = node.pop(SETTING_BOUND, None)
    if setting is not None:
        _bound(node, bounds[setting])
    for value in node.values():
        apply_settings(value, bounds)


def _bound(schema: dict[str, Any], value: int) -> None:
    if schema.get("type") == "array":
        schema["maxItems"] = value
    elif schema.get("type") == "integer":
        schema["maximum"] = value
    for branch in schema.get("anyOf", ()):
        _bound(branch, value)
