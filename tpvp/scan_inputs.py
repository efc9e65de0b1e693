"""Inputs of a scan that the service and the SDK's in-process backend derive the same way (one place).

A *scan* is one cycle's depth frames of one plant and their fusion (:func:`tpvp.fusion.fuse_frames`).
What a robot sends (a camera as a preset name, the full model or ``sensor_msgs/CameraInfo``
fields; a depth image as PNG or ``.npy`` bytes or an array; the optical frame's pose; partial
:class:`~tpvp.fusion.FusionConfig` overrides) becomes the library's objects here, and every
refusal is an :class:`~tpvp.errors.InputError` whose code says what is wrong:

========================== ===================================================================
``unknown_camera_preset``  a camera name that is not one of :data:`tpvp.sim.camera.PRESETS`
``invalid_camera``         a camera model the library refuses (K with skew, min_range >= max_range)
``image_too_large``        an image (or camera) side above :data:`tpvp.limits.MAX_FRAME_SIDE`
``invalid_depth``          bytes that are no PNG / ``.npy`` image, or an array that is not 2-D
``invalid_depth_dtype``    an 8-bit or colour PNG, a float16 / bool / object array
``depth_size_mismatch``    an image whose size is not its camera's
``empty_depth``            an image without one depth within the camera's range (all 0, NaN)
``invalid_position``       a position with NaN or Inf
``invalid_orientation``    a zero, non-unit or non-finite quaternion (x, y, z, w)
``frame_misses_plant``     a frame whose points, placed by its pose, (almost) all lie outside the
                           plant's region (:func:`check_frame_sees`): a wrong pose or axes
``invalid_input``          a fusion override the config does not know or the bounds refuse
========================== ===================================================================

Messages start with the name the caller gives (``frames[3].depth``, ``camera``, ``fusion``), so a
refused frame of a batch is named by its index.

A stored frame is kept as its depth in metres (float32), its camera (:meth:`Camera.to_dict`) and
the pose as sent; :func:`stored_frame` rebuilds the :class:`~tpvp.frames.DepthFrame` from those
the same way in the service's planning processes and in the SDK's in-process backend, so both
fuse the same frames into the same points.
"""

from __future__ import annotations

import base64
import binascii
import io
import math
from typing import Any, Mapping

import numpy as np

from tpvp.errors import InputError
from tpvp.frames import DepthFrame, camera_from_info, check_depth_image, frame_pose
from tpvp.limits import MAX_FRAME_SIDE
from tpvp.sim.camera import PRESETS, Camera, camera_from

__all__ = [
    "DEPTH_DTYPES",
    "FRAME_CHECK_POINTS",
    "MIN_FUSION_OUTPUT_VOXEL",
    "MIN_FUSION_VOXEL",
    "MIN_PLANT_FRACTION",
    "MIN_REGION_MARGIN",
    "REGION_MARGIN",
    "check_frame_sees",
    "check_frames_see",
    "depth_image",
    "frame_extent",
    "frame_record",
    "fusion_config",
    "fusion_plant_scale",
    "fusion_summary",
    "plant_region",
    "scan_camera",
    "scan_frame",
    "stored_frame",
    "stored_frames",
    "wire_depth",
]

#: The dtypes of a depth image (as :func:`tpvp.frames.check_depth_image` takes them): 16- and
#: 32-bit integers times a depth scale, or float metres.
DEPTH_DTYPES = (np.dtype(np.uint16), np.dtype(np.uint32), np.dtype(np.int32), np.dtype(np.float32),
                np.dtype(np.float64))
#: Finest TSDF voxel a fusion override may ask for, metres at plant scale 1 (the default is
#: 0.0005: a quarter of it already means 16 times the voxels).
MIN_FUSION_VOXEL = 0.0002
#: Finest output cell a fusion override may ask for, metres at plant scale 1 (default 0.002).
MIN_FUSION_OUTPUT_VOXEL = 0.0005
#: Most alignment points per frame a fusion override may ask for (default 1000).
MAX_FUSION_ICP_POINTS = 20_000
#: A numeric plant scale of a fusion override lies within these (a 1 cm seedling to a 12 m tree).
FUSION_PLANT_SCALE_RANGE = (0.05, 100.0)

#: A frame is refused (``frame_misses_plant``) when fewer than this fraction of its sampled
#: valid points lie within the plant's region (:func:`check_frame_sees`).
MIN_PLANT_FRACTION = 0.01
#: The plant's region is its reference points' bounding box grown on every side by this
#: fraction of the box's largest side ...
REGION_MARGIN = 0.5
#: ... and by at least this many metres (a seedling's box, or a single flat frame's).
MIN_REGION_MARGIN = 0.05
#: About this many of a frame's pixels are looked at by the region checks (a regular grid).
FRAME_CHECK_POINTS = 4096
#: A frame's extent (:func:`frame_extent`) spans these percentiles of its points per axis.
EXTENT_PERCENTILES = (1.0, 99.0)

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_DEPTH_PNG_MODES = ("I;16", "I;16B", "I;16L", "I")


# -- camera -----------------------------------------------------------------------------------


def scan_camera(spec: "str | Mapping[str, Any] | Camera | None", *, name: str = "camera",
                max_side: int = MAX_FRAME_SIDE) -> Camera:
    """The :class:`Camera` of a scan or frame: a preset name (None: ``paper``), a mapping of the
    full model's fields (``width, height, fx, fy, cx, cy, min_range, max_range, distortion``), a
    mapping of ``CameraInfo`` fields (``width, height, K, D, distortion_model`` and optionally
    ``min_range, max_range``; told apart by ``K``), or a camera."""
    if isinstance(spec, str) and spec not in PRESETS:
        raise InputError(f"{name}: unknown camera preset {spec!r}; known: {', '.join(sorted(PRESETS))}",
                         "unknown_camera_preset")
    try:
        if isinstance(spec, Mapping) and "K" in spec:
            info = {k: v for k, v in spec.items() if v is not None}
            camera = camera_from_info(**info)
        else:
            camera = camera_from(dict(spec) if isinstance(spec, Mapping) else spec)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: {exc}", "invalid_camera") from None
    if max(camera.width, camera.height) > max_side:
        raise InputError(f"{name}: a {camera.width} x {camera.height} camera exceeds the largest image side of "
                         f"{max_side} pixels", "image_too_large")
    return camera


# -- depth images -----------------------------------------------------------------------------


def depth_image(data: bytes, encoding: str, *, name: str = "depth", max_side: int = MAX_FRAME_SIDE) -> np.ndarray:
    """The depth image of PNG (16-bit grayscale) or ``.npy`` bytes, in its own dtype.

    The image's size and dtype are read from its header before its pixels: an image larger
    than ``max_side`` or of a dtype that is no depth image is refused without decoding it.
    """
    if not data:
        raise InputError(f"{name}: the depth image is empty (0 bytes)", "invalid_depth")
    if encoding == "npy":
        return _npy_depth(data, name, max_side)
    if encoding == "png":
        return _png_depth(data, name, max_side)
    raise InputError(f"{name}: depth encoding must be 'png' or 'npy', got {encoding!r}", "invalid_depth")


def wire_depth(text: str, encoding: str, *, name: str = "depth", max_side: int = MAX_FRAME_SIDE) -> np.ndarray:
    """The depth image of a JSON frame's base64 ``depth`` (:func:`depth_image`)."""
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise InputError(f"{name} is not valid base64", "invalid_depth") from None
    return depth_image(data, encoding, name=name, max_side=max_side)


def _npy_depth(data: bytes, name: str, max_side: int) -> np.ndarray:
    buffer = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(buffer)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(buffer)
    except (ValueError, OSError, EOFError, SyntaxError, TypeError):
        raise InputError(f"{name}: the depth bytes are not a .npy array; send a numpy array saved with "
                         "numpy.save", "invalid_depth") from None
    _check_shape(shape, name, max_side)
    _check_dtype(dtype, name)
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError):
        raise InputError(f"{name}: the depth .npy is truncated or corrupt", "invalid_depth") from None
    return array


def _png_depth(data: bytes, name: str, max_side: int) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not data.startswith(_PNG_MAGIC):
        raise InputError(f"{name}: the depth bytes are not a PNG image", "invalid_depth")
    try:
        with Image.open(io.BytesIO(data), formats=["PNG"]) as image:
            width, height = image.size
            if max(width, height) > max_side:
                raise InputError(f"{name}: a {width} x {height} image exceeds the largest side of {max_side} pixels",
                                 "image_too_large")
            if image.mode not in _DEPTH_PNG_MODES:
                raise InputError(f"{name}: a depth PNG must be 16-bit grayscale, got PIL mode {image.mode!r} "
                                 "(an 8-bit or colour image is not a depth image)", "invalid_depth_dtype")
            array = np.asarray(image)
    except Image.DecompressionBombError:
        raise InputError(f"{name}: the PNG exceeds the largest side of {max_side} pixels", "image_too_large") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{name}: the depth PNG is truncated or corrupt", "invalid_depth") from None
    if array.dtype != np.uint16:
        if array.min(initial=0) < 0 or array.max(initial=0) > 65535:
            raise InputError(f"{name}: a depth PNG must hold 16-bit values", "invalid_depth_dtype")
        array = array.astype(np.uint16)
    return array


def _check_shape(shape: tuple[int, ...], name: str, max_side: int) -> None:
    if len(shape) == 3 and shape[2] == 1:
        shape = shape[:2]
    if len(shape) != 2:
        raise InputError(f"{name}: a depth image must be 2-D (height, width), got shape {tuple(shape)}",
                         "invalid_depth")
    if max(shape) > max_side:
        raise InputError(f"{name}: a {shape[1]} x {shape[0]} image exceeds the largest side of {max_side} pixels",
                         "image_too_large")


def _check_dtype(dtype: np.dtype, name: str) -> None:
    if dtype.newbyteorder("=") not in DEPTH_DTYPES:
        raise InputError(f"{name}: depth image dtype {dtype} is not a depth image; use uint16 with a depth_scale "
                         "(e.g. millimetres, ROS 16UC1) or float32 metres (32FC1)", "invalid_depth_dtype")


# -- frames -----------------------------------------------------------------------------------


def scan_frame(image: Any, camera: Camera, *, position: Any, orientation: Any, depth_scale: float = 0.001,
               view_id: str | None = None, name: str = "frame", max_side: int = MAX_FRAME_SIDE) -> DepthFrame:
    """One frame of a scan: ``image`` (uint16 times ``depth_scale`` metres per unit, or float
    metres) taken by ``camera`` from the optical-frame pose ``position`` (3,) metres,
    ``orientation`` (x, y, z, w). Refused with a code (module docstring) naming ``name``."""
    _frame_pose(position, orientation, name=name, view_id=view_id)
    if not (isinstance(depth_scale, (int, float)) and math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"{name}.depth_scale must be a positive number of metres per unit, got {depth_scale!r}")
    array = np.asarray(image)
    _check_shape(array.shape, f"{name}.depth", max_side)
    _check_dtype(array.dtype, f"{name}.depth")
    if not array.dtype.isnative:
        array = array.astype(array.dtype.newbyteorder("="))
    if array.ndim == 3:
        array = array[:, :, 0]
    if array.shape != (camera.height, camera.width):
        raise InputError(f"{name}.depth: the image is {array.shape[1]} x {array.shape[0]} pixels but its camera's "
                         f"intrinsics are for {camera.width} x {camera.height}", "depth_size_mismatch")
    try:
        depth = check_depth_image(array, camera, depth_scale=depth_scale, name=f"{name}.depth")
    except ValueError as exc:  # size and dtype are checked above: what is left is no valid depth
        raise InputError(str(exc), "empty_depth") from None
    frame = stored_frame(depth, camera, position, orientation, view_id=view_id, name=name)
    if not frame.valid.any():
        raise InputError(f"{name}.depth: no pixel has a depth within the camera's range "
                         f"({camera.min_range:g} - {camera.max_range:g} m)", "empty_depth")
    return frame


def stored_frame(depth: np.ndarray, camera: "Camera | Mapping[str, Any]", position: Any, orientation: Any, *,
                 view_id: str | None = None, name: str = "frame") -> DepthFrame:
    """The :class:`DepthFrame` of a stored frame: ``depth`` (H, W) float32 metres, the camera
    (or its :meth:`Camera.to_dict`) and the pose as it was sent (the pose's id is ``view_id``,
    else ``name``)."""
    cam = camera if isinstance(camera, Camera) else Camera(**camera)
    return DepthFrame(np.asarray(depth, dtype=np.float32), cam, _frame_pose(position, orientation, name=name,
                                                                           view_id=view_id), view_id)


def frame_record(frame: DepthFrame, *, position: Any, orientation: Any) -> dict[str, Any]:
    """What is kept of a checked frame besides its depth (JSON-ready): the view id, the camera
    (:meth:`Camera.to_dict`), the position and orientation as sent (:func:`stored_frame` rebuilds
    the pose from them), the normalised pose, the image size, the valid pixels and the frame's
    :func:`frame_extent` (the reference of the scan's later frames when the plant has no prior)."""
    pose = frame.pose.summary()
    return {"view_id": frame.view_id, "camera": frame.camera.to_dict(),
            "position": [float(v) for v in np.asarray(position, dtype=np.float64).reshape(-1)],
            "orientation": [float(v) for v in np.asarray(orientation, dtype=np.float64).reshape(-1)],
            "pose": {"position": pose["position"], "orientation": pose["orientation"]},
            "width": frame.camera.width, "height": frame.camera.height, "valid_pixels": int(frame.valid.sum()),
            "extent": frame_extent(frame).tolist()}


def stored_frames(depths: list[np.ndarray], records: list[Mapping[str, Any]]) -> list[DepthFrame]:
    """The frames of a scan from their depths and :func:`frame_record` records, in order (the
    pose of frame ``i`` without a view id is named ``frame-i``)."""
    return [stored_frame(depth, r["camera"], r["position"], r["orientation"], view_id=r.get("view_id"),
                         name=f"frame-{i}") for i, (depth, r) in enumerate(zip(depths, records))]


def _frame_pose(position: Any, orientation: Any, *, name: str, view_id: str | None):
    p = np.asarray(position, dtype=np.float64).reshape(-1)
    q = np.asarray(orientation, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise InputError(f"{name}.position must be 3 finite numbers (x, y, z metres), got {p.tolist()}",
                         "invalid_position")
    if q.shape != (4,) or not np.isfinite(q).all():
        raise InputError(f"{name}.orientation must be 4 finite numbers (x, y, z, w), got {q.tolist()}",
                         "invalid_orientation")
    try:
        return frame_pose(p, q, name=f"{name}.orientation", view_id=view_id or name)
    except ValueError as exc:
        raise InputError(str(exc), "invalid_orientation", getattr(exc, "details", None)) from None


# -- does a frame see the plant? -------------------------------------------------------------


def _sampled_points(frame: DepthFrame) -> np.ndarray:
    """World points ``(K, 3)`` of about :data:`FRAME_CHECK_POINTS` valid pixels on a regular grid
    (all valid pixels when the grid holds none)."""
    height, width = frame.depth.shape
    step = max(1, math.isqrt(height * width // FRAME_CHECK_POINTS))
    grid = np.zeros((height, width), dtype=bool)
    grid[::step, ::step] = True
    mask = frame.valid & grid
    return frame.points(mask if mask.any() else None)


def frame_extent(frame: DepthFrame) -> np.ndarray:
    """``(2, 3)`` float64 lower and upper corners, world metres, of the box spanning the
    :data:`EXTENT_PERCENTILES` of the frame's sampled points per axis (a stray far pixel does not
    stretch it)."""
    return np.percentile(_sampled_points(frame), EXTENT_PERCENTILES, axis=0)


def plant_region(reference_points: Any) -> tuple[np.ndarray, np.ndarray]:
    """The plant's region: lower and upper corners ``(3,)`` of the bounding box of
    ``reference_points`` (N, 3) world metres, grown on every side by ``m = max(REGION_MARGIN * s,
    MIN_REGION_MARGIN)``, ``s`` the box's largest side. Half the plant's size on each side leaves
    room for a cycle's growth and a plant moved a little since its prior."""
    lower, upper, _ = _region(reference_points)
    return lower, upper


def _region(reference_points: Any) -> tuple[np.ndarray, np.ndarray, float]:
    points = np.asarray(reference_points, dtype=np.float64).reshape(-1, 3)
    lower, upper = points.min(axis=0), points.max(axis=0)
    margin = max(REGION_MARGIN * float((upper - lower).max()), MIN_REGION_MARGIN)
    return lower - margin, upper + margin, margin


def check_frame_sees(frame: DepthFrame, reference_points: Any, *, name: str = "frame",
                     reference: str = "the plant's prior") -> None:
    """Refuse (``frame_misses_plant``) a frame that does not look at the plant.

    The frame's valid pixels (:data:`FRAME_CHECK_POINTS` of them on a grid) are placed in the
    world by its pose; the frame is refused when fewer than :data:`MIN_PLANT_FRACTION` of them
    lie within :func:`plant_region` of ``reference_points`` (N, 3) world metres. A frame aimed at
    the plant has the plant, its pot and the ground next to them in that region, most of its
    pixels at a working distance; a frame whose pose is wrong (the camera body's axes, x forward, sent
    for its optical frame's, z forward; a pose in another frame) has none there, or only a few
    stray pixels: 1 % tells the two apart. ``reference`` names the reference in the message; the
    details hold the fraction within, the region and the distances of the points' centroid and
    of the nearest point to it (metres).
    """
    points = _sampled_points(frame)
    if not len(points):  # no pixel within the camera's range: scan_frame refuses such a frame
        return
    lower, upper, margin = _region(reference_points)
    outside = np.maximum(np.maximum(lower - points, points - upper), 0.0)
    distance = np.sqrt((outside * outside).sum(axis=1))
    fraction = float(np.mean(distance == 0.0))
    if fraction >= MIN_PLANT_FRACTION:
        return
    centroid = points.mean(axis=0)
    gap = np.maximum(np.maximum(lower - centroid, centroid - upper), 0.0)
    centroid_distance = float(np.sqrt(gap @ gap))
    raise InputError(
        f"{name}: the frame does not look at the plant: {fraction:.1%} of its points lie within the plant's "
        f"region (the bounding box of {reference} grown by {margin:.2f} m; at least {MIN_PLANT_FRACTION:.0%} "
        f"must), their centroid is {centroid_distance:.2f} m from it and the nearest point "
        f"{float(distance.min()):.2f} m; check the pose (position x, y, z metres in the world frame, orientation "
        "x, y, z, w) and that it is the camera's optical frame (z forward, x right, y down), not the camera "
        "body's (x forward)",
        "frame_misses_plant",
        details={"inside_fraction": fraction, "centroid_distance": centroid_distance,
                 "nearest_distance": float(distance.min()),
                 "region": {"min": lower.tolist(), "max": upper.tolist()}})


def check_frames_see(frames: "list[DepthFrame]", names: "list[str]", *, prior_points: Any = None,
                     records: "list[Mapping[str, Any]]" = ()) -> None:
    """Check a request's frames with :func:`check_frame_sees` as if they came one by one.

    The reference is the plant's latest prior (``prior_points`` (N, 3); its bounding box's two
    corners are enough) when it has one, else the scan's earlier frames: the :func:`frame_extent`
    of each stored record (``records``) and of each frame before it in the request. A scan's
    first frame of a plant without a prior is not checked (nothing to compare it with).
    """
    if prior_points is not None:
        for frame, name in zip(frames, names):
            check_frame_sees(frame, prior_points, name=name)
        return
    extents = [np.asarray(r["extent"], dtype=np.float64) for r in records if r.get("extent") is not None]
    for frame, name in zip(frames, names):
        if extents:
            check_frame_sees(frame, np.vstack(extents), name=name, reference="the scan's earlier frames")
        extents.append(frame_extent(frame))


# -- fusion -----------------------------------------------------------------------------------


def fusion_config(overrides: Mapping[str, Any] | None, *, name: str = "fusion"):
    """The :class:`~tpvp.fusion.FusionConfig` of a scan's partial overrides, validated and bounded
    (:data:`MIN_FUSION_VOXEL`, :data:`MIN_FUSION_OUTPUT_VOXEL`, :data:`MAX_FUSION_ICP_POINTS`,
    :data:`FUSION_PLANT_SCALE_RANGE`); ``invalid_input`` naming ``name.<field>`` otherwise."""
    from pydantic import ValidationError

    from tpvp.fusion import FusionConfig

    if overrides is not None and not isinstance(overrides, Mapping):
        raise InputError(f"{name} must be an object of FusionConfig settings")
    try:
        config = FusionConfig.model_validate(dict(overrides or {}))
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join([name, *map(str, error["loc"])])
        if error["type"] == "extra_forbidden":
            raise InputError(f"{where} is not a known setting; known: {', '.join(FusionConfig.model_fields)}") from None
        raise InputError(f"{where}: {error['msg']}") from None
    bounds = (("voxel_size", config.voxel_size, MIN_FUSION_VOXEL, None),
              ("output_voxel", config.output_voxel, MIN_FUSION_OUTPUT_VOXEL, None),
              ("icp_points", config.icp_points, None, MAX_FUSION_ICP_POINTS),
              ("plant_scale", config.plant_scale if config.plant_scale != "auto" else None, *FUSION_PLANT_SCALE_RANGE))
    for field, value, low, high in bounds:
        if value is not None and ((low is not None and value < low) or (high is not None and value > high)):
            limits = " and ".join(x for x in (f">= {low:g}" if low is not None else "",
                                              f"<= {high:g}" if high is not None else "") if x)
            raise InputError(f"{name}.{field}={value:g} is out of bounds (must be {limits})")
    return config


def fusion_plant_scale(config, prior: np.ndarray | None) -> float | None:
    """The plant scale to fuse a scan at: ``None`` (``config``'s own, a number or 'auto' from
    the frames) when the config gives a number or there is no prior, else the prior's scale
    (:func:`tpvp.scale.resolve_plant_scale`): the same lengths as the cycle's planning."""
    from tpvp.scale import resolve_plant_scale

    if config.plant_scale != "auto" or prior is None:
        return None
    return resolve_plant_scale("auto", prior)


def fusion_summary(model) -> dict[str, Any]:
    """:meth:`FusedModel.summary` with JSON's nulls for NaN (the first frame's fitness, a frame
    that was not refined)."""
    return _no_nan(model.summary())


def _no_nan(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_no_nan(v) for v in value]
    return value
