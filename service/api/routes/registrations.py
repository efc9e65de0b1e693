"""Registrations: the plant's prior warped onto an observation and inflated (the approximation)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.encoders import jsonable_encoder

from ... import planning
from ...errors import media_type, responses
from ...models import PointsPublic, RegistrationCreate, RegistrationPublic, RegistrationsPublic
from ...storage import RegistrationRecord
from ..clouds import BINARY_CLOUD_CONTENT, cloud_download, cloud_response, parse_binary, parse_inline
from ..deps import (API_PREFIX, Limit, Offset, IdempotencyKey, PlanningDep, PlantIdPath, PriorVersionQuery, RecordIdPath, StoreDep,
                    TenantDep)
from ..idempotency import body_hash, idempotent
from ..links import PageLinks, PageLinksDep
from ..public import body_ref, parse_json

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["registrations"])


def registration_public(r: RegistrationRecord, links: PageLinks | None) -> RegistrationPublic:
    """The registration's answer; ``links`` signs its ``page_url`` (None: added per answer later)."""
    return RegistrationPublic.model_validate({
        **r.result, "approximation_url": f"/v1/plants/{r.plant_id}/registrations/{r.id}/approximation",
        "page_url": None if links is None else links.registration(r.plant_id, r.id)})


@router.post(
    "/{plant_id}/register", status_code=201, response_model=RegistrationPublic,
    responses={201: {"description": "Registered", "links": {
        "plan": {"operationId": "plans-plan", "parameters": {"plant_id": "$response.body#/plant_id"},
                 "requestBody": {"registration_id": "$response.body#/id", "view_space": {"preset": "hemisphere", "n": 8}}},
        "get_registration": {"operationId": "registrations-get_registration", "parameters": {
            "plant_id": "$response.body#/plant_id", "registration_id": "$response.body#/id"}}}},
        **responses(404, 413, 415, 503, 504)},
    openapi_extra={"requestBody": {"required": True, "content": {
        "application/json": {"schema": body_ref(RegistrationCreate)}, **BINARY_CLOUD_CONTENT}}})
async def register(plant_id: PlantIdPath, request: Request, ctx: PlanningDep, links: PageLinksDep,
                   idempotency_key: IdempotencyKey = None, prior_version: PriorVersionQuery = None):
    """Register the plant's prior onto an observation (JSON ``RegistrationCreate`` or a binary cloud),
    or onto a scan's fused frames (``scan_id``: fused now when it has no current fusion).

    Returns the registration: Chamfer distances before and after, timings and the link to the
    inflated approximation P~+ that plans are computed on.
    """
    raw = await request.body()
    ctype = media_type(request.headers.get("content-type"))

    async def compute() -> tuple[int, dict[str, Any]]:
        version, config, scan_id, observation = prior_version, None, None, None
        if ctype == "application/json":
            body = parse_json(RegistrationCreate, raw)
            if body.observation is not None:
                observation = parse_inline(body.observation, ctx.settings, name="observation")
            version, config, scan_id = body.prior_version or prior_version, body.config, body.scan_id
        else:
            observation = parse_binary(raw, ctype, ctx.settings, name="observation")
        record = await planning.register(ctx, plant_id, observation, prior_version=version, config=config,
                                         scan_id=scan_id)
        return 201, jsonable_encoder(registration_public(record, None))

    return await idempotent(ctx, f"register:{plant_id}", idempotency_key,
                            body_hash(ctype, raw, str(prior_version)), compute,
                            annotate=lambda p: {**p, "page_url": links.registration(plant_id, p["id"])})


@router.get("/{plant_id}/registrations", responses=responses(404))
def list_registrations(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, links: PageLinksDep,
                       limit: Limit = 50, offset: Offset = 0) -> RegistrationsPublic:
    """The plant's latest registrations, newest first (``count``: all it keeps)."""
    regs, count = store.list_registrations(tenant, plant_id, limit=limit, offset=offset)
    return RegistrationsPublic(data=[registration_public(r, links) for r in regs], count=count)


@router.get("/{plant_id}/registrations/{registration_id}", responses=responses(404))
def get_registration(plant_id: PlantIdPath, registration_id: RecordIdPath, tenant: TenantDep, store: StoreDep,
                     links: PageLinksDep) -> RegistrationPublic:
    """One registration, with a fresh ``page_url``."""
    return registration_public(store.get_registration(tenant, plant_id, registration_id), links)


@router.get("/{plant_id}/registrations/{registration_id}/approximation", response_class=Response, responses={
    200: {"content": cloud_download(body_ref(PointsPublic)),
          "description": "The approximation P~+ (warped prior, observation and inflation points)"}, **responses(404)})
def download_approximation(plant_id: PlantIdPath, registration_id: RecordIdPath, tenant: TenantDep, store: StoreDep,
                           format: Literal["npy", "ply", "pcd", "json"] = "npy",
                           binary: Annotated[bool, Query(description="Binary PLY/PCD (false: ascii).")] = True,
                           cloud: Annotated[Literal["approximation", "warped", "observation"], Query(
                               description="Which cloud: the approximation (default), the warped prior, the observation.")] = "approximation") -> Response:
    """A registration's approximation cloud (or its warped prior / observation) in ``format``."""
    _, arrays = store.load_registration(tenant, plant_id, registration_id)
    return cloud_response(arrays[cloud], format, binary=binary)
