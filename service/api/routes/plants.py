"""Plants and their prior models: an append-only history of versions per plant."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Header, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from ... import planning
from ...errors import APIError, media_type, responses
from ...models import HEADER_VALUE_PATTERN, LABEL_PATTERN, PlantPublic, PlantsPublic, PointsPublic, PriorCreate, PriorVersionPublic, PriorVersionsPublic
from ..clouds import BINARY_CLOUD_CONTENT, check_points, cloud_download, cloud_response, parse_binary
from ..deps import API_PREFIX, Limit, Offset, PlanningDep, PlantIdPath, VersionPath, StoreDep, TenantDep
from ..public import body_ref, parse_json, plant_public, version_public
from ...storage import PriorVersionRecord

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["plants"])

Label = Annotated[str | None, Query(max_length=128, pattern=LABEL_PATTERN, description="Client label of a binary upload (cycle, date).")]
IfMatch = Annotated[str | None, Header(alias="If-Match", max_length=256, pattern=HEADER_VALUE_PATTERN,
                                       description="ETag of the version being replaced.")]
IfNoneMatch = Annotated[str | None, Header(alias="If-None-Match", max_length=256, pattern=HEADER_VALUE_PATTERN,
                                           description="`*` to create only (412 when the plant exists).")]


@router.get("", responses=responses())
def list_plants(tenant: TenantDep, store: StoreDep, limit: Limit = 50, offset: Offset = 0) -> PlantsPublic:
    """The tenant's plants, ordered by id."""
    plants, count = store.list_plants(tenant, limit=limit, offset=offset)
    return PlantsPublic(data=[plant_public(p) for p in plants], count=count)


@router.get("/{plant_id}", responses=responses(404))
def get_plant(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, response: Response) -> PlantPublic:
    """A plant with its latest prior version; ``ETag`` names that version."""
    plant = store.get_plant(tenant, plant_id)
    response.headers["ETag"] = plant.prior.etag
    return plant_public(plant)


@router.delete("/{plant_id}", status_code=204, responses=responses(404, 412))
def delete_plant(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, if_match: IfMatch = None) -> Response:
    """Delete a plant, its prior history, registrations, plans and scans (``If-Match`` optional; a
    plant that has only scans, a first cycle, is deleted too)."""
    store.delete_plant(tenant, plant_id, if_match=if_match)
    return Response(status_code=204)


@router.put(
    "/{plant_id}/prior", status_code=201, responses={
        200: {"model": PriorVersionPublic, "description": "Replaced"},
        201: {"description": "Created", "links": {
            "register": {"operationId": "registrations-register", "parameters": {"plant_id": "$response.body#/plant_id"}},
            "get_plant": {"operationId": "plants-get_plant", "parameters": {"plant_id": "$response.body#/plant_id"}},
            "get_version": {"operationId": "plants-get_version", "parameters": {
                "plant_id": "$response.body#/plant_id", "version": "$response.body#/version"}}}},
        **responses(404, 412, 413, 415, 428, 504)},
    openapi_extra={"requestBody": {"required": True, "content": {
        "application/json": {"schema": body_ref(PriorCreate)}, **BINARY_CLOUD_CONTENT}}})
async def put_prior(plant_id: PlantIdPath, request: Request, response: Response, ctx: PlanningDep,
                    label: Label = None, if_match: IfMatch = None,
                    if_none_match: IfNoneMatch = None) -> PriorVersionPublic:
    """Create the plant (201) or append a new prior version (200, needs ``If-Match``).

    The body is ``.npy``, PLY or PCD (ascii or binary) by Content-Type, or JSON ``PriorCreate``:
    ``points``, or the ``scan_id`` of a scan of this plant whose fused model becomes the prior
    (fused now when it has no current fusion; how a first cycle creates the plant).
    """
    raw = await request.body()
    ctype = media_type(request.headers.get("content-type"))
    settings, conditions = ctx.settings, {"if_match": if_match, "if_none_match": if_none_match}
    if ctype == "application/json":
        body = parse_json(PriorCreate, raw)
        label = body.label if body.label is not None else label
        if body.scan_id is not None:
            version, created = await planning.prior_from_scan(ctx, plant_id, body.scan_id, label=label, **conditions)
            return _written(plant_id, response, version, created)
        if len(body.points) > settings.max_json_points:
            raise APIError(422, "too_many_points", f"{len(body.points)} JSON points exceed the limit of "
                           f"{settings.max_json_points}; send a binary body (application/x-npy)")
        points = check_points(body.points, settings, name="points")
    else:
        points = parse_binary(raw, ctype, settings, name="prior")
    version, created = await run_in_threadpool(ctx.store.put_prior, ctx.tenant, plant_id, points, label=label,
                                               **conditions)
    return _written(plant_id, response, version, created)


def _written(plant_id: str, response: Response, version: PriorVersionRecord, created: bool) -> PriorVersionPublic:
    response.status_code = 201 if created else 200
    response.headers["ETag"] = version.etag
    if created:
        response.headers["Location"] = f"/v1/plants/{plant_id}"
    return version_public(version)


@router.get("/{plant_id}/prior", responses={304: {"description": "Not modified (If-None-Match)"}, **responses(404)})
def get_prior(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, response: Response,
              if_none_match: IfNoneMatch = None) -> PriorVersionPublic:
    """Metadata of the latest prior version; ``ETag`` names it."""
    version = store.get_version(tenant, plant_id)
    if if_none_match is not None and version.etag in [t.strip() for t in if_none_match.split(",")]:
        return Response(status_code=304, headers={"ETag": version.etag})  # type: ignore[return-value]
    response.headers["ETag"] = version.etag
    return version_public(version)


@router.get("/{plant_id}/prior/versions", responses=responses(404))
def list_versions(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, limit: Limit = 50,
                  offset: Offset = 0) -> PriorVersionsPublic:
    """The plant's prior versions, oldest first."""
    versions, count = store.list_versions(tenant, plant_id, limit=limit, offset=offset)
    return PriorVersionsPublic(data=[version_public(v) for v in versions], count=count)


@router.get("/{plant_id}/prior/versions/{version}", responses=responses(404))
def get_version(plant_id: PlantIdPath, version: VersionPath, tenant: TenantDep, store: StoreDep,
                response: Response) -> PriorVersionPublic:
    """Metadata of one prior version."""
    record = store.get_version(tenant, plant_id, version)
    response.headers["ETag"] = record.etag
    return version_public(record)


@router.get("/{plant_id}/prior/versions/{version}/cloud", response_class=Response, responses={
    200: {"content": cloud_download(body_ref(PointsPublic)), "description": "The cloud in the chosen format"},
    **responses(404)})
def download_version(plant_id: PlantIdPath, version: VersionPath, tenant: TenantDep, store: StoreDep,
                     format: Literal["npy", "ply", "pcd", "json"] = "npy",
                     binary: Annotated[bool, Query(description="Binary PLY/PCD (false: ascii).")] = True) -> Response:
    """One prior version's points in ``format`` (float64 metres for npy)."""
    record, points = store.load_prior(tenant, plant_id, version)
    return cloud_response(points, format, binary=binary, headers={"ETag": record.etag})
