"""Scans: one cycle's depth frames of one plant, and their fusion into one surface.

A scan belongs to the tenant's plant id without needing the plant's prior (a first cycle has
none yet): create it, add frames (one by one, JSON or binary, or in batches), fuse them, then use
``scan_id`` wherever a plan, registration, NBV or prior takes an observation.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.encoders import jsonable_encoder

from tpvp.errors import InputError

from ... import planning
from ...errors import media_type, responses
from ...models import (MAX_INT, PLANT_ID_PATTERN, VIEW_ID_PATTERN, FrameCreate, FramePublic, FramesCreate,
                       FramesPublic, FusionPublic, PointsPublic, ScanCreate, ScanPublic, ScansPublic)
from ..clouds import cloud_download, cloud_response
from ..deps import API_PREFIX, IdempotencyKey, PlanningDep, PlantIdPath, StoreDep, TenantDep
from ..frames import BINARY_FRAME_CONTENT, binary_frame, json_frame
from ..idempotency import body_hash, idempotent
from ..public import body_ref, frame_public, fusion_public, parse_json, scan_public

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["scans"])

ScanIdPath = Annotated[str, Path(pattern=PLANT_ID_PATTERN, max_length=64, description="Id of a scan (`scan_...`).")]
Limit = Annotated[int, Query(ge=1, le=200, description="Page size.")]
Offset = Annotated[int, Query(ge=0, le=MAX_INT, description="Items to skip.")]
_PLY = "application/x-ply"
_SCAN_LINKS = {"get_scan": {"operationId": "scans-get_scan", "parameters": {
    "plant_id": "$response.body#/plant_id", "scan_id": "$response.body#/id"}}}


@router.post("/{plant_id}/scans", status_code=201, response_model=ScanPublic,
             responses={201: {"description": "Created", "links": _SCAN_LINKS}, **responses(413)})
async def create_scan(plant_id: PlantIdPath, body: ScanCreate, ctx: PlanningDep, idempotency_key: IdempotencyKey = None):
    """A new, empty scan of the plant (the plant need not exist yet): its camera, the depth scale
    of 16-bit images and fusion overrides, all checked now. Only the newest `TPVP_KEEP_SCANS`
    scans of a plant are kept."""
    async def compute() -> tuple[int, dict[str, Any]]:
        return 201, jsonable_encoder(scan_public(await planning.create_scan(ctx, plant_id, body)))

    return await idempotent(ctx, f"scan:{plant_id}", idempotency_key,
                            body_hash(body.model_dump_json()), compute)


@router.get("/{plant_id}/scans", responses=responses())
def list_scans(plant_id: PlantIdPath, tenant: TenantDep, store: StoreDep, limit: Limit = 50, offset: Offset = 0) -> ScansPublic:
    """The plant's scans, newest first (an empty list for a plant without scans)."""
    scans, count = store.list_scans(tenant, plant_id, limit=limit, offset=offset)
    return ScansPublic(data=[scan_public(x) for x in scans], count=count)


@router.get("/{plant_id}/scans/{scan_id}", responses=responses(404))
def get_scan(plant_id: PlantIdPath, scan_id: ScanIdPath, tenant: TenantDep, store: StoreDep) -> ScanPublic:
    """One scan: its camera, frames and last fusion (``stale`` when frames came after it)."""
    return scan_public(store.get_scan(tenant, plant_id, scan_id))


@router.post(
    "/{plant_id}/scans/{scan_id}/frames", status_code=201, response_model=FramePublic,
    responses={201: {"description": "Stored"}, **responses(404, 413, 415)},
    openapi_extra={"requestBody": {"required": True, "content": {
        "application/json": {"schema": body_ref(FrameCreate)}, **BINARY_FRAME_CONTENT}}})
async def add_frame(
    plant_id: PlantIdPath, scan_id: ScanIdPath, request: Request, ctx: PlanningDep,
    idempotency_key: IdempotencyKey = None,
    position: Annotated[str | None, Query(max_length=256, description="With a binary body: the optical frame's "
                                          "position `x,y,z`, metres.")] = None,
    orientation: Annotated[str | None, Query(max_length=256, description="With a binary body: the optical frame's "
                                             "orientation `qx,qy,qz,qw` (unit quaternion).")] = None,
    view_id: Annotated[str | None, Query(pattern=VIEW_ID_PATTERN, description="With a binary body: the view the "
                                         "frame was taken from.")] = None,
    depth_scale: Annotated[float | None, Query(gt=0, le=1.0, description="With a binary body: metres per unit of a "
                                               "16-bit image (default the scan's).")] = None,
):
    """Add one frame: JSON ``FrameCreate`` (base64 image), or the image itself as the body
    (``image/png``: 16-bit grayscale; ``application/x-npy``: uint16 or float metres) with the pose
    in the query. The frame is checked against its camera, and that it looks at the plant (422
    ``frame_misses_plant`` when its points miss the region of the latest prior, else of the scan's
    earlier frames), before anything is stored."""
    raw = await request.body()
    ctype = media_type(request.headers.get("content-type"))
    query = (position, orientation, view_id, depth_scale)
    if ctype == "application/json":
        if any(v is not None for v in query):
            raise InputError("position, orientation, view_id and depth_scale go in the JSON body; the query "
                             "parameters are for binary bodies")
        body = parse_json(FrameCreate, raw)

        def parse(scan):
            return [json_frame(body, scan, ctx.settings, name="frame")]
    else:
        def parse(scan):
            return [binary_frame(raw, ctype, scan, ctx.settings, position=position, orientation=orientation,
                                 view_id=view_id, depth_scale=depth_scale)]

    async def compute() -> tuple[int, dict[str, Any]]:
        records = await planning.add_frames(ctx, plant_id, scan_id, 1, parse)
        return 201, jsonable_encoder(frame_public(records[0]))

    return await idempotent(ctx, f"frame:{plant_id}:{scan_id}", idempotency_key,
                            body_hash(ctype, raw, repr(query)), compute)


@router.post("/{plant_id}/scans/{scan_id}/frames/batch", status_code=201, response_model=FramesPublic,
             responses=responses(404, 413))
async def add_frames(plant_id: PlantIdPath, scan_id: ScanIdPath, body: FramesCreate, ctx: PlanningDep,
                     idempotency_key: IdempotencyKey = None):
    """Add several frames at once, all or none: every frame is checked as if sent one by one (a
    refusal names its index, ``frames[i]``) before any is stored."""
    def parse(scan):
        return [json_frame(f, scan, ctx.settings, name=f"frames[{i}]") for i, f in enumerate(body.frames)]

    async def compute() -> tuple[int, dict[str, Any]]:
        records = await planning.add_frames(ctx, plant_id, scan_id, len(body.frames), parse)
        return 201, jsonable_encoder(FramesPublic(data=[frame_public(r) for r in records], count=len(records)))

    return await idempotent(ctx, f"frames:{plant_id}:{scan_id}", idempotency_key,
                            body_hash(body.model_dump_json()), compute)


@router.post("/{plant_id}/scans/{scan_id}/fuse", status_code=201, response_model=FusionPublic, responses={
    200: {"model": FusionPublic, "description": "Already fused: the stored fusion covers the scan's frames"},
    201: {"description": "Fused"}, **responses(404, 503, 504)})
async def fuse_scan(plant_id: PlantIdPath, scan_id: ScanIdPath, ctx: PlanningDep, response: Response) -> FusionPublic:
    """Fuse the scan's frames into one surface (pose refinement and TSDF fusion, ``tpvp.fusion``)
    in a planning process; a stored fusion that covers exactly the current frames is returned
    as it is (200). The plant scale is the plant's latest prior's when it has one."""
    scan, points = await planning.fuse_scan(ctx, plant_id, scan_id)
    response.status_code = 201 if points is not None else 200
    return fusion_public(scan)


@router.get("/{plant_id}/scans/{scan_id}/model", response_class=Response, responses={
    200: {"content": cloud_download(body_ref(PointsPublic)), "description": "The fused points in the chosen format"},
    **responses(404, 409)})
def download_scan_model(plant_id: PlantIdPath, scan_id: ScanIdPath, tenant: TenantDep, store: StoreDep,
                        format: Literal["npy", "ply", "pcd", "json"] = "npy",
                        binary: Annotated[bool, Query(description="Binary PLY/PCD (false: ascii).")] = True) -> Response:
    """The scan's fused points (float64 metres for npy); 404 ``not_fused`` before its first
    fusion, 409 ``fusion_stale`` when frames were added after it."""
    _, points = store.load_scan_points(tenant, plant_id, scan_id)
    return cloud_response(points, format, binary=binary)


@router.get("/{plant_id}/scans/{scan_id}/mesh", response_class=Response, responses={
    200: {"content": {_PLY: {"schema": {"type": "string", "format": "binary"}}},
          "description": "The fused triangle mesh, binary little-endian PLY"}, **responses(404, 409)})
def download_scan_mesh(plant_id: PlantIdPath, scan_id: ScanIdPath, tenant: TenantDep, store: StoreDep) -> Response:
    """The scan's fused surface as a triangle mesh (binary PLY: float x, y, z vertices and
    ``list uchar int`` faces); the errors of the model download."""
    _, mesh = store.load_scan_mesh(tenant, plant_id, scan_id)
    return Response(mesh, media_type=_PLY)
