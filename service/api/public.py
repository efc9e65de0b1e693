"""Store records -> wire models, and JSON bodies parsed by hand (routes with several body types)."""

from __future__ import annotations

from typing import TypeVar

from pydantic import BaseModel, ValidationError

from ..errors import APIError
from ..models import BoundingBox, PlantPublic, PriorVersionPublic
from ..storage import PlantRecord, PriorVersionRecord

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


def parse_json(model: type[M], raw: bytes) -> M:
    """``model`` from a raw JSON body; 422 ``validation_error`` like FastAPI's own."""
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = [{"loc": ["body", *e.get("loc", ())], "msg": e.get("msg", ""), "type": e.get("type", "")}
                  for e in exc.errors()]
        first = errors[0]
        raise APIError(422, "validation_error", f"{'.'.join(map(str, first['loc']))}: {first['msg']}",
                       details=errors) from None


def json_schema_of(model: type[BaseModel]) -> dict:
    """``model``'s JSON schema with references into ``#/components/schemas``."""
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    schema.pop("$defs", None)
    return schema
