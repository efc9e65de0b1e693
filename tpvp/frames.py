"""Depth frames: what a robot's depth camera records at one pose.

A :class:`DepthFrame` is one depth image, the camera that took it and the pose of the camera's
optical frame in the world, as a robot records them (``sensor_msgs/Image``, ``CameraInfo`` and
the transform tree, or a RealSense / Azure Kinect SDK):

- ``depth``: ``(height, width)`` float32, metres along the optical axis (z, not the ray length),
  0 where the camera returned nothing. A 16-bit image is converted with its ``depth_scale``
  (metres per unit, 0.001 for ROS ``16UC1`` millimetres); a float image (ROS ``32FC1``) is metres
  with NaN or Inf for no return.
- ``camera``: a :class:`~tpvp.sim.camera.Camera` (intrinsics, plumb_bob distortion, range).
  :func:`camera_from_info` builds one from ``CameraInfo`` fields (``K``, ``D``, ``width``,
  ``height``).
- ``pose``: a :class:`~tpvp.viewspace.View`: the optical frame (z forward, x right, y down, ROS
  REP 103) in the world frame, position in metres and orientation as a quaternion
  **(x, y, z, w)**. :func:`frame_pose` accepts a quaternion whose norm is within
  :data:`QUATERNION_TOLERANCE` of 1 (float noise; it is normalised) and refuses any other.

Pixel coordinates follow ROS / OpenCV: the centre of the top-left pixel is ``(u, v) = (0, 0)``,
u to the right (columns), v down (rows). :func:`pixel_rays` inverts the camera's distortion so
every pixel has the ray ``(x, y, 1)`` of the undistorted normalised image plane: a pixel of depth
z is the point ``z * (x, y, 1)`` in the optical frame.

Every check raises :class:`ValueError` naming the frame and what is wrong (a size that does not
match the camera, a dtype that is not a depth image, an image with no valid depth, a pose that is
not a rigid transform).
"""

from __future__ import annotations

import functools
import io
import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from tpvp.sim.camera import Camera, camera_from
from tpvp.viewspace import QUATERNION_TOLERANCE, View, matrix_to_quaternion, unit_quaternion

__all__ = [
    "DEPTH_ENCODINGS",
    "QUATERNION_TOLERANCE",
    "DepthFrame",
    "camera_from_info",
    "check_depth_image",
    "decode_depth",
    "encode_depth",
    "frame_pose",
    "pixel_rays",
]

#: Encodings of a depth image sent as bytes: a 16-bit grayscale PNG, or a ``.npy`` array
#: (uint16 with a depth scale, or float32 / float64 metres).
DEPTH_ENCODINGS = ("png", "npy")
#: Largest image side accepted, pixels (a 4K depth camera is 3840 wide).
MAX_IMAGE_SIDE = 8192

_INTEGER_DTYPES = (np.uint16, np.uint32, np.int32)
_FLOAT_DTYPES = (np.float32, np.float64)


def frame_pose(position: Any, orientation: Any, *, name: str = "frame", view_id: str | None = None) -> View:
    """The optical frame's pose as a :class:`View` (id ``view_id`` or ``name``).

    ``orientation`` is (x, y, z, w). Raises ValueError naming ``name`` when a component is not
    finite, the quaternion is zero, or its norm differs from 1 by more than
    :data:`QUATERNION_TOLERANCE` (relative; :func:`tpvp.viewspace.unit_quaternion`, the check
    of every quaternion a request brings); within it the quaternion is normalised.
    """
    try:
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        q = np.asarray(orientation, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: position and orientation must be numbers") from None
    if p.shape != (3,) or q.shape != (4,):
        raise ValueError(f"{name}: position must have 3 components and orientation 4 (x, y, z, w), "
                         f"got {p.shape[0]} and {q.shape[0]}")
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise ValueError(f"{name}: position or orientation has NaN or Inf components")
    return View(view_id or name, p, unit_quaternion(q, f"{name}: orientation"))


def pose_from_matrix(matrix: np.ndarray, *, name: str = "frame", view_id: str | None = None) -> View:
    """A 4x4 rigid transform optical frame -> world as a :class:`View`; ValueError when it is not one."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise ValueError(f"{name}: a pose matrix must be a finite 4x4 array, got shape {m.shape}")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: the last row of a rigid transform must be (0, 0, 0, 1)")
    try:
        q = matrix_to_quaternion(m[:3, :3])
    except ValueError:
        raise ValueError(f"{name}: the pose's rotation is not orthonormal with determinant +1") from None
    return View(view_id or name, m[:3, 3], q)


def camera_from_info(*, width: int, height: int, K: Sequence[float], D: Sequence[float] = (),
                     distortion_model: str = "plumb_bob", min_range: float = 0.0,
                     max_range: float = 10.0) -> Camera:
    """A :class:`Camera` from ``sensor_msgs/CameraInfo`` fields.

    ``K`` is the row-major 3x3 intrinsic matrix (fx 0 cx / 0 fy cy / 0 0 1), ``D`` the
    ``plumb_bob`` (or ``rational_polynomial`` with its extra terms zero) coefficients
    (k1, k2, p1, p2, k3; fewer are padded with zeros). The range is not part of CameraInfo: it
    defaults to 0-10 m (set the depth camera's own). ValueError naming the field otherwise.
    """
    k = np.asarray(K, dtype=np.float64).reshape(-1)
    if k.shape != (9,) or not np.isfinite(k).all():
        raise ValueError(f"camera K must be 9 finite numbers (row-major 3x3), got {k.shape[0]}")
    if k[1] != 0 or k[3] != 0 or k[6] != 0 or k[7] != 0 or k[8] != 1:
        raise ValueError("camera K must be [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew)")
    if distortion_model not in ("plumb_bob", "rational_polynomial", "none", ""):
        raise ValueError(f"camera distortion_model {distortion_model!r} is not supported; use plumb_bob")
    d = np.asarray(D, dtype=np.float64).reshape(-1)
    if not np.isfinite(d).all():
        raise ValueError("camera D must be finite")
    if len(d) > 5 and np.any(d[5:] != 0):
        raise ValueError(f"camera D has {len(d)} coefficients with non-zero terms beyond k3; only plumb_bob "
                         "(k1, k2, p1, p2, k3) is supported")
    d = np.concatenate([d[:5], np.zeros(max(0, 5 - len(d)))])
    return Camera(width=width, height=height, fx=float(k[0]), fy=float(k[4]), cx=float(k[2]), cy=float(k[5]),
                  min_range=min_range, max_range=max_range, distortion=tuple(d))


def check_depth_image(image: Any, camera: Camera, *, depth_scale: float = 1.0, name: str = "frame") -> np.ndarray:
    """``image`` as ``(height, width)`` float32 metres, 0 where there is no return.

    uint16 (and int32 / uint32) images are multiplied by ``depth_scale`` (metres per unit); float
    images are metres, NaN / Inf / negative values meaning no return. Raises ValueError naming
    ``name`` for a size that is not the camera's, a dtype that is not a depth image, a bad depth
    scale, or an image without a single valid depth.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise ValueError(f"{name}: a depth image must be 2-D (height, width), got shape {arr.shape}")
    if arr.shape != (camera.height, camera.width):
        raise ValueError(f"{name}: depth image is {arr.shape[1]} x {arr.shape[0]} pixels but the camera's "
                         f"intrinsics are for {camera.width} x {camera.height}")
    if arr.dtype in _INTEGER_DTYPES:
        if not (isinstance(depth_scale, (int, float)) and math.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"{name}: depth_scale must be a positive number of metres per unit, got {depth_scale!r}")
        depth = arr.astype(np.float32) * np.float32(depth_scale)
        depth[arr <= 0] = 0.0
    elif arr.dtype in _FLOAT_DTYPES:
        depth = arr.astype(np.float32, copy=True)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    else:
        raise ValueError(f"{name}: depth image dtype {arr.dtype} is not a depth image; use uint16 with a "
                         "depth_scale (e.g. millimetres, 16UC1) or float32 metres (32FC1)")
    if not (depth > 0).any():
        raise ValueError(f"{name}: depth image has no valid depth (every pixel is 0, NaN or Inf)")
    return np.ascontiguousarray(depth)


def decode_depth(data: bytes, encoding: str, *, name: str = "frame") -> np.ndarray:
    """The depth image of ``data`` as a numpy array in its own dtype (uint16 or float).

    ``encoding`` is ``"png"`` (16-bit grayscale, ``I;16``) or ``"npy"`` (a plain array, never
    pickled objects). ValueError naming ``name`` when the bytes are not such an image.
    """
    if encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"{name}: depth encoding must be one of {list(DEPTH_ENCODINGS)}, got {encoding!r}")
    if not data:
        raise ValueError(f"{name}: the depth image is empty (0 bytes)")
    if encoding == "npy":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError):
            raise ValueError(f"{name}: the depth bytes are not a .npy array of numbers (truncated, another "
                             "format, or Python objects); send a numpy array saved with numpy.save") from None
        if not isinstance(arr, np.ndarray):
            raise ValueError(f"{name}: the depth .npy holds no array")
        return arr
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format != "PNG":
                raise ValueError(f"{name}: the depth bytes are a {img.format} image, not a PNG")
            if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise ValueError(f"{name}: a depth PNG must be 16-bit grayscale, got PIL mode {img.mode!r} "
                                 "(an 8-bit or colour image is not a depth image)")
            arr = np.asarray(img)
    except UnidentifiedImageError:
        raise ValueError(f"{name}: the depth bytes are not a PNG image") from None
    except OSError as exc:
        raise ValueError(f"{name}: the depth PNG is truncated or corrupt ({_first_line(exc)})") from None
    if arr.dtype != np.uint16:
        if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
            raise ValueError(f"{name}: a depth PNG must hold 16-bit values")
        arr = arr.astype(np.uint16)
    return arr


def encode_depth(depth: np.ndarray, encoding: Literal["png", "npy"] = "png", *, depth_scale: float = 0.001) -> bytes:
    """Bytes of a metric depth image ``(H, W)``: a 16-bit PNG of ``depth / depth_scale`` (rounded;
    depths beyond 65535 units are refused) or a float32 ``.npy`` (``depth_scale`` unused)."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be 2-D, got shape {depth.shape}")
    if encoding == "npy":
        buf = io.BytesIO()
        np.save(buf, depth, allow_pickle=False)
        return buf.getvalue()
    if encoding != "png":
        raise ValueError(f"encoding must be one of {list(DEPTH_ENCODINGS)}, got {encoding!r}")
    units = np.where(np.isfinite(depth) & (depth > 0), np.rint(depth / depth_scale), 0)
    if units.max(initial=0) > 65535:
        raise ValueError(f"depth {float(depth.max()):.3f} m does not fit 16 bits at depth_scale {depth_scale:g}")
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(units.astype(np.uint16)).save(buf, format="PNG")
    return buf.getvalue()


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


@functools.lru_cache(maxsize=8)
def _rays(camera: Camera) -> np.ndarray:
    height, width = camera.height, camera.width
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    xd = np.broadcast_to((u - camera.cx) / camera.fx, (height, width))
    yd = np.broadcast_to(((v - camera.cy) / camera.fy)[:, None], (height, width))
    x, y = np.array(xd), np.array(yd)
    if camera.distorted:
        x, y = _undistort(camera, x, y)
    rays = np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)
    rays.setflags(write=False)
    return rays


def _undistort(camera: Camera, xd: np.ndarray, yd: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Normalised undistorted coordinates of distorted ones (fixed-point inversion of plumb_bob)."""
    k1, k2, p1, p2, k3 = camera.distortion
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y


def pixel_rays(camera: Camera) -> np.ndarray:
    """``(height, width, 3)`` float32 rays ``(x, y, 1)`` of every pixel centre in the optical
    frame (the camera's distortion inverted; read-only, cached per camera)."""
    return _rays(camera)


@dataclass(frozen=True, eq=False)
class DepthFrame:
    """One depth image of ``camera`` at ``pose`` (see the module docstring).

    Attributes:
        depth: ``(height, width)`` float32 metres along the optical axis, 0 = no return.
        camera: The camera's intrinsics, distortion and range.
        pose: The optical frame in the world (a :class:`View`; its id is ``view_id`` when the
            frame was taken from a view of the view space, else the frame's name).
        view_id: Id of the view of the view space the robot took the frame from, or None.
    """

    depth: np.ndarray
    camera: Camera
    pose: View
    view_id: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.camera, Camera):
            object.__setattr__(self, "camera", camera_from(self.camera))
        if not isinstance(self.pose, View):
            raise ValueError("frame pose must be a View (use frame_pose(position, orientation))")
        if not np.issubdtype(np.asarray(self.depth).dtype, np.floating):
            raise ValueError(f"frame {self.pose.id!r}: DepthFrame takes depth in metres as floats; build a frame "
                             "from a 16-bit image with DepthFrame.from_image(image, camera, depth_scale=...)")
        depth = check_depth_image(self.depth, self.camera, name=f"frame {self.pose.id!r}")
        depth.setflags(write=False)
        object.__setattr__(self, "depth", depth)

    @classmethod
    def from_image(cls, image: Any, camera: "Camera | str | Mapping[str, Any]", *, position: Any,
                   orientation: Any, depth_scale: float = 0.001, view_id: str | None = None,
                   name: str = "frame") -> "DepthFrame":
        """A frame from a raw depth image (uint16 x ``depth_scale``, or float metres), the camera
        (a preset name, a mapping of its fields or a :class:`Camera`) and the optical frame's
        position and quaternion (x, y, z, w)."""
        cam = camera_from(camera)
        pose = frame_pose(position, orientation, name=name, view_id=view_id)
        depth = check_depth_image(image, cam, depth_scale=depth_scale, name=name)
        return cls(depth, cam, pose, view_id)

    @property
    def matrix(self) -> np.ndarray:
        """4x4 pose optical frame -> world."""
        return self.pose.matrix

    @property
    def valid(self) -> np.ndarray:
        """``(height, width)`` bool: pixels with a depth within the camera's range."""
        return valid_mask(self.depth, self.camera)

    def camera_points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Optical-frame points ``(K, 3)`` float64 of the valid pixels (or of ``mask``), row-major."""
        mask = self.valid if mask is None else mask
        return (pixel_rays(self.camera)[mask] * self.depth[mask][:, None]).astype(np.float64)

    def points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """World points ``(K, 3)`` float64 metres of the valid pixels (or of ``mask``)."""
        return self.camera_points(mask) @ self.pose.rotation.T + self.pose.position

    def with_pose(self, pose: View) -> "DepthFrame":
        """The same image at another pose (a refined one)."""
        return DepthFrame(self.depth, self.camera, pose, self.view_id)

    def summary(self) -> dict:
        """Plain, JSON-ready data: view id, pose, image size and valid pixels."""
        return {"view_id": self.view_id, "pose": self.pose.summary(), "width": self.camera.width,
                "height": self.camera.height, "valid_pixels": int(self.valid.sum())}


def valid_mask(depth: np.ndarray, camera: Camera, rays: np.ndarray | None = None) -> np.ndarray:
    """Pixels whose depth is positive and whose ray length lies within the camera's range
    (``rays``: the pixels' :func:`pixel_rays`, default the whole image's)."""
    rays = pixel_rays(camera) if rays is None else rays
    ray_norm = np.sqrt(rays[..., 0] ** 2 + rays[..., 1] ** 2 + 1.0)
    distance = depth * ray_norm
    return (depth > 0) & (distance >= camera.min_range) & (distance <= camera.max_range)
