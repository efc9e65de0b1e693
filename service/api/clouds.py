"""Point clouds in and out of HTTP: Content-Type negotiation, limits and plausibility checks."""

from __future__ import annotations

import base64
import binascii

import numpy as np
from fastapi import Response
from fastapi.responses import JSONResponse

from tpvp.data.readers import encode_cloud, parse_cloud
from tpvp.limits import check_cloud

from ..core.config import Settings
from ..errors import APIError
from ..models import CloudCreate

#: Content-Type -> reader format of binary cloud bodies.
CONTENT_TYPES = {
    "application/x-npy": "npy",
    "application/x-ply": "ply",
    "application/x-pcd": "pcd",
}
#: Download format -> Content-Type.
MEDIA_TYPES = {"npy": "application/x-npy", "ply": "application/x-ply", "pcd": "application/x-pcd",
               "json": "application/json"}

#: The ``requestBody`` of routes that take a cloud as a binary body (OpenAPI). npy comes last:
#: openapi-python-client sends a binary body with the last binary type an operation declares.
BINARY_CLOUD_CONTENT = {ct: {"schema": {"type": "string", "format": "binary"}}
                        for ct in sorted(CONTENT_TYPES, key=lambda ct: ct == "application/x-npy")}


def cloud_download(json_schema: dict) -> dict[str, dict]:
    """The ``content`` of a cloud download's 200 (OpenAPI): the binary formats, npy (the
    default) first, as binary strings, then ``?format=json`` with ``json_schema``."""
    binary = {"schema": {"type": "string", "format": "binary"}}
    return {**{t: binary for f, t in MEDIA_TYPES.items() if f != "json"}, "application/json": {"schema": json_schema}}


def parse_binary(data: bytes, content_type: str, settings: Settings, *, name: str) -> np.ndarray:
    """Points of a binary cloud body; 415 for an unknown Content-Type."""
    fmt = CONTENT_TYPES.get(content_type)
    if fmt is None:
        known = ", ".join([*CONTENT_TYPES, "application/json"])
        found = f"the Content-Type header {content_type!r} is not a cloud format" if content_type else \
            "the Content-Type header is missing"
        raise APIError(415, "unsupported_media_type", f"{name}: {found}; send one of {known}")
    if not data:
        raise APIError(422, "invalid_cloud", f"{name}: empty body")
    return check_points(parse_cloud(data, fmt), settings, name=name)


def parse_inline(cloud: CloudCreate, settings: Settings, *, name: str) -> np.ndarray:
    """Points of a :class:`CloudCreate` (JSON points or base64 data)."""
    if cloud.points is not None:
        if len(cloud.points) > settings.max_json_points:
            raise APIError(422, "too_many_points", f"{name}: {len(cloud.points)} JSON points exceed the limit of "
                           f"{settings.max_json_points}; send a binary body (application/x-npy)")
        return check_points(np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3), settings, name=name)
    try:
        raw = base64.b64decode(cloud.data or "", validate=True)
    except (binascii.Error, ValueError):
        raise APIError(422, "invalid_cloud", f"{name}.data is not valid base64") from None
    return check_points(parse_cloud(raw, cloud.format or ""), settings, name=name)


def check_points(points: np.ndarray, settings: Settings, *, name: str) -> np.ndarray:
    """Finite (N, 3) float64 within the point limit and a plausible metric extent."""
    return check_cloud(points, name, max_points=settings.max_points, max_extent_m=settings.max_extent_m)


def cloud_response(points: np.ndarray, fmt: str, *, binary: bool = True, headers: dict[str, str] | None = None) -> Response:
    """A download of ``points`` in ``fmt`` (npy, ply, pcd or json)."""
    if fmt == "json":
        return JSONResponse({"points": points.tolist(), "count": int(len(points))}, headers=headers)
    if fmt not in ("npy", "ply", "pcd"):
        raise APIError(422, "invalid_format", f"format must be npy, ply, pcd or json, got {fmt!r}")
    return Response(encode_cloud(points, fmt, binary=binary), media_type=MEDIA_TYPES[fmt], headers=headers)
