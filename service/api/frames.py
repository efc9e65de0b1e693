"""Depth frames in from HTTP: a JSON ``FrameCreate`` (base64 image) or a binary image body with
the pose in the query, checked into the depth (float32 metres) and record a scan stores.

The checks themselves are the library's (:mod:`tpvp.scan_inputs`), so the SDK's in-process
backend refuses the same frames with the same codes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from tpvp.errors import InputError
from tpvp.frames import DepthFrame
from tpvp.scan_inputs import depth_image, frame_record, scan_camera, scan_frame, wire_depth
from tpvp.sim.camera import Camera

from ..core.config import Settings
from ..errors import APIError
from ..models import FrameCreate, scan_camera_spec
from ..storage import ScanRecord

#: Content-Type -> depth encoding of binary frame bodies.
FRAME_CONTENT_TYPES = {"image/png": "png", "application/x-npy": "npy"}
#: The binary ``requestBody`` content of the frame route (OpenAPI).
BINARY_FRAME_CONTENT = {ct: {"schema": {"type": "string", "format": "binary"}} for ct in FRAME_CONTENT_TYPES}


class Parsed(NamedTuple):
    """A checked frame: the name its refusals carry (``frame``, ``frames[i]``), the library frame
    (its ``depth`` (H, W) float32 metres is what is stored) and its record
    (:func:`tpvp.scan_inputs.frame_record`)."""

    name: str
    frame: DepthFrame
    record: dict[str, Any]


def camera_of(spec: Any, settings: Settings, *, name: str = "camera") -> Camera:
    """The library camera of a request's scan camera (preset, full model or CameraInfo)."""
    return scan_camera(scan_camera_spec(spec), name=name, max_side=settings.max_frame_side)


def json_frame(body: FrameCreate, scan: ScanRecord, settings: Settings, *, name: str) -> Parsed:
    """A JSON frame of ``scan`` (its camera and depth scale unless the frame gives its own)."""
    camera = camera_of(body.camera, settings, name=f"{name}.camera") if body.camera is not None else Camera(**scan.camera)
    image = wire_depth(body.depth, body.encoding, name=f"{name}.depth", max_side=settings.max_frame_side)
    return _checked(image, camera, settings, position=body.position, orientation=body.orientation,
                    depth_scale=body.depth_scale or scan.depth_scale, view_id=body.view_id, name=name)


def binary_frame(raw: bytes, content_type: str, scan: ScanRecord, settings: Settings, *, position: str | None,
                 orientation: str | None, view_id: str | None, depth_scale: float | None) -> Parsed:
    """A binary frame (``image/png`` or ``application/x-npy``) of ``scan``; the pose comes in the
    query as ``position=x,y,z`` and ``orientation=qx,qy,qz,qw``; 415 for another Content-Type."""
    encoding = FRAME_CONTENT_TYPES.get(content_type)
    if encoding is None:
        known = ", ".join([*FRAME_CONTENT_TYPES, "application/json"])
        found = f"the Content-Type header {content_type!r} is not a depth image format" if content_type else \
            "the Content-Type header is missing"
        raise APIError(415, "unsupported_media_type", f"frame: {found}; send one of {known}")
    image = depth_image(raw, encoding, name="frame.depth", max_side=settings.max_frame_side)
    p = _numbers(position, 3, "frame.position", "invalid_position")
    q = _numbers(orientation, 4, "frame.orientation", "invalid_orientation")
    return _checked(image, Camera(**scan.camera), settings, position=p, orientation=q,
                    depth_scale=depth_scale or scan.depth_scale, view_id=view_id, name="frame")


def _checked(image: np.ndarray, camera: Camera, settings: Settings, *, position: Any, orientation: Any,
             depth_scale: float, view_id: str | None, name: str) -> Parsed:
    frame = scan_frame(image, camera, position=position, orientation=orientation, depth_scale=depth_scale,
                       view_id=view_id, name=name, max_side=settings.max_frame_side)
    return Parsed(name, frame, frame_record(frame, position=position, orientation=orientation))


def _numbers(text: str | None, count: int, name: str, code: str) -> list[float]:
    """``count`` comma-separated numbers of a query parameter (finiteness is the frame check's)."""
    if text is None:
        raise InputError(f"{name}: the query parameter {name.split('.')[-1]}= is required with a binary body "
                         f"({count} comma-separated numbers)", code)
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{name} must be {count} comma-separated numbers, got {text!r}", code) from None
    if len(values) != count:
        raise InputError(f"{name} must be {count} comma-separated numbers, got {len(values)}", code)
    return values
