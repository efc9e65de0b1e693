"""The depth camera model of the simulated scanner, the visibility stage and the NBV.

A pinhole camera with optional plumb_bob (Brown-Conrady) distortion, as ROS ``CameraInfo``
describes it: image ``width`` x ``height`` pixels, focal lengths ``fx``, ``fy`` and principal
point ``cx``, ``cy`` in pixels, distortion ``(k1, k2, p1, p2, k3)``, and the range of a depth
ray, ``min_range`` to ``max_range`` metres (distance from the camera centre). Pixel coordinates
follow the optical frame of :mod:`tpvp.viewspace` (x right, y down, z forward): with
``x' = x / z``, ``y' = y / z``, ``r^2 = x'^2 + y'^2``::

    radial = 1 + k1 r^2 + k2 r^4 + k3 r^6
    x'' = x' radial + 2 p1 x' y' + p2 (r^2 + 2 x'^2)
    y'' = y' radial + p1 (r^2 + 2 y'^2) + 2 p2 x' y'
    u = fx x'' + cx,   v = fy y'' + cy

A point is in view when z > 0, (u, v) falls inside the image, its distance is within range and,
with radial distortion, the radial map is still increasing at its r (beyond that radius a
polynomial model folds back and would wrongly place far-off-axis points in the image).

Presets (:data:`PRESETS`, :meth:`Camera.preset`): ``paper`` is the simulator behind the paper's
numbers (the default); the others carry the vendors' published resolution, field of view and
range, with the focal lengths derived from the nominal field of view (``fx = (width / 2) /
tan(HFOV / 2)``) and zero distortion; a calibrated device's own intrinsics are better and can
be given as a full model. Values and sources: ``docs/planning.md`` ("The camera").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from tpvp.viewspace import View

__all__ = ["Camera", "PRESETS", "camera_from", "check_reach"]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (pixels), plumb_bob distortion and the depth range (metres)."""

    width: int = 1280
    height: int = 720
    fx: float = 915.607
    fy: float = 913.327
    cx: float = 647.145
    cy: float = 372.515
    max_range: float = 1.0
    min_range: float = 0.0
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"camera.{name} must be a positive integer (pixels), got {value!r}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and math.isfinite(value) and value > 0):
                raise ValueError(f"camera.{name} must be a positive focal length in pixels, got {value!r}")
        for name in ("cx", "cy", "min_range", "max_range"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"camera.{name} must be finite, got {getattr(self, name)!r}")
        if not self.min_range >= 0:
            raise ValueError(f"camera.min_range must be >= 0, got {self.min_range!r}")
        if not self.max_range > self.min_range:
            raise ValueError(f"camera.min_range must be below camera.max_range, got "
                             f"{self.min_range!r} >= {self.max_range!r}")
        distortion = tuple(float(d) for d in np.asarray(self.distortion, dtype=np.float64).ravel())
        if len(distortion) != 5:
            raise ValueError(f"camera.distortion must hold 5 plumb_bob coefficients (k1, k2, p1, p2, k3), "
                             f"got {len(distortion)}")
        if not all(math.isfinite(d) for d in distortion):
            raise ValueError("camera.distortion must be finite")
        object.__setattr__(self, "distortion", distortion)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def preset(cls, name: str) -> "Camera":
        """The named camera (:data:`PRESETS`)."""
        try:
            return PRESETS[name]
        except (KeyError, TypeError):
            raise ValueError(f"camera preset must be one of {sorted(PRESETS)}, got {name!r}") from None

    def to_dict(self) -> dict[str, Any]:
        """The model as plain data (the HTTP API's full camera)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["distortion"] = list(self.distortion)
        return out

    def scaled(self, factor: float) -> "Camera":
        """The same camera with its range multiplied by ``factor`` (a plant ``factor`` times larger)."""
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"factor must be positive, got {factor!r}")
        return Camera(**{**self.to_dict(), "min_range": self.min_range * factor,
                         "max_range": self.max_range * factor})

    def to_camera(self, points: np.ndarray, view: View) -> np.ndarray:
        """World points ``(N, 3)`` into the view's optical frame ``(N, 3)``."""
        return (np.asarray(points, dtype=np.float64) - view.position) @ view.rotation

    @property
    def distorted(self) -> bool:
        return any(d != 0.0 for d in self.distortion)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(N, 2)`` (u, v) of optical-frame points (z > 0 assumed)."""
        z = points_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = points_cam[:, 0] / z, points_cam[:, 1] / z
        if self.distorted:
            x, y = self._distort(x, y)
        return np.column_stack([self.fx * x + self.cx, self.fy * y + self.cy])

    def _distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2, k3 = self.distortion
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def _radial_increasing(self, points_cam: np.ndarray) -> np.ndarray:
        """Mask: d(r radial(r))/dr > 0 at the point's undistorted radius (no fold-back)."""
        k1, k2, _, _, k3 = self.distortion
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = (points_cam[:, 0] ** 2 + points_cam[:, 1] ** 2) / points_cam[:, 2] ** 2
        return 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3)) > 0

    def in_frustum(self, points: np.ndarray, view: View) -> np.ndarray:
        """Boolean mask ``(N,)``: the point projects into the image and lies within range."""
        cam = self.to_camera(points, view)
        uv = self.project(cam)
        dist = np.linalg.norm(cam, axis=1)
        mask = (
            (cam[:, 2] > 0)
            & (uv[:, 0] >= 0) & (uv[:, 0] < self.width)
            & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
            & (dist <= self.max_range) & (dist >= self.min_range)
        )
        if self.distorted:
            mask &= self._radial_increasing(cam)
        return mask


def _nominal(width: int, height: int, hfov_deg: float, vfov_deg: float, min_range: float,
             max_range: float) -> Camera:
    """A camera from the vendor's nominal field of view: centred principal point, no distortion."""
    fx = round((width / 2) / math.tan(math.radians(hfov_deg) / 2), 1)
    fy = round((height / 2) / math.tan(math.radians(vfov_deg) / 2), 1)
    return Camera(width, height, fx, fy, width / 2, height / 2, max_range, min_range)


#: Named cameras. ``paper``: the simulator behind the paper's figures (RealSense-like 1280 x 720,
#: rays up to 1.0 m). The others: vendor data sheets, focal lengths from the nominal field of view.
PRESETS: dict[str, Camera] = {
    "paper": Camera(),
    # Intel RealSense D435 depth: 1280 x 720, 87 x 58 degrees, ideal range 0.3-3 m.
    "realsense_d435": _nominal(1280, 720, 87.0, 58.0, 0.3, 3.0),
    # Intel RealSense D405 depth at 848 x 480 (min-Z 7 cm there; 10 cm at 1280 x 720),
    # 87 x 58 degrees, ideal range 7-50 cm.
    "realsense_d405": _nominal(848, 480, 87.0, 58.0, 0.07, 0.5),
    # Azure Kinect depth, NFOV unbinned: 640 x 576, 75 x 65 degrees, operating range 0.5-3.86 m.
    "azure_kinect_nfov": _nominal(640, 576, 75.0, 65.0, 0.5, 3.86),
}


#: Fields a camera given as a mapping must have (min_range defaults to 0, distortion to none).
_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy", "max_range")


def camera_from(spec: "Camera | str | Mapping[str, Any] | None") -> Camera:
    """A :class:`Camera` from a preset name, a full mapping of its fields or a camera (None: ``paper``).

    Raises ValueError naming the field that is wrong (``camera.fx`` ...), an unknown field or
    an unknown preset.
    """
    if spec is None:
        return PRESETS["paper"]
    if isinstance(spec, Camera):
        return spec
    if isinstance(spec, str):
        return Camera.preset(spec)
    if isinstance(spec, Mapping):
        known = {f.name for f in fields(Camera)}
        unknown = sorted(set(spec) - known)
        if unknown:
            raise ValueError(f"camera: unknown fields {unknown}; known: {sorted(known)}")
        missing = [name for name in _REQUIRED if name not in spec]
        if missing:
            raise ValueError(f"camera: missing fields {missing} (a full camera needs {list(_REQUIRED)})")
        values = dict(spec)
        if values.get("distortion") is None:
            values.pop("distortion", None)
        return Camera(**values)
    raise ValueError(f"camera must be a preset name or a mapping of camera fields, got {type(spec).__name__}")


#: Points of the sample :func:`check_reach` tests before the whole cloud.
_REACH_SAMPLE = 4096


def check_reach(camera: Camera, positions: np.ndarray, points: np.ndarray) -> None:
    """Refuse a view space from which the camera cannot see the plant at all.

    ``positions (V, 3)`` are the views' centres and ``points (K, 3)`` the plant, metres. Raises
    ValueError with the distances when every view is out of range of every point (the plant's
    nearest point farther than ``max_range``) or too close (its farthest point, bounded by its
    box corners, nearer than ``min_range``).
    """
    from tpvp.neighbours import Neighbours

    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    points = np.asarray(points, dtype=np.float64)
    low, high = np.min(points, axis=0), np.max(points, axis=0)
    corners = np.array([[a, b, c] for a in (low[0], high[0]) for b in (low[1], high[1]) for c in (low[2], high[2])])
    farthest = np.linalg.norm(positions[:, None, :] - corners[None, :, :], axis=2).max(axis=1)
    # A sample of the points first: its nearest distances are no shorter than the whole
    # cloud's, so a view in range of the sample is in range of the cloud (a large cloud's tree
    # is built only when the sample finds no such view).
    samples = [points]
    if len(points) > 2 * _REACH_SAMPLE:
        samples.insert(0, points[:: len(points) // _REACH_SAMPLE])
    for sample in samples:
        nearest = Neighbours(sample).query(positions)[0]
        if ((nearest <= camera.max_range) & (farthest >= camera.min_range)).any():
            return
    raise ValueError(
        f"camera cannot see the plant from any view: the views are {nearest.min():.3f}-{farthest.max():.3f} m "
        f"from the plant (nearest point {nearest.min():.3f} m) but the camera's range is "
        f"{camera.min_range:.3f}-{camera.max_range:.3f} m; move the views to within range (a view "
        f"space radius that fits the plant) or choose a camera whose range fits"
    )
