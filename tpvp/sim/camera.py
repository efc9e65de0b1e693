"""The pinhole depth camera of the simulator (and of the planner's visibility model).

Defaults are the RealSense-like intrinsics of the simulator behind the paper's numbers
(REFERENCE 3): 1280 x 720 pixels, fx 915.607, fy 913.327, cx 647.145, cy 372.515, rays up to
1.0 m. Pixel coordinates follow the optical frame of :mod:`tpvp.viewspace` (x right, y down,
z forward): ``u = fx * x / z + cx``, ``v = fy * y / z + cy``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tpvp.viewspace import View


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (pixels) and the maximum range of a depth ray (metres)."""

    width: int = 1280
    height: int = 720
    fx: float = 915.607
    fy: float = 913.327
    cx: float = 647.145
    cy: float = 372.515
    max_range: float = 1.0
    min_range: float = 0.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera image size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.max_range > self.min_range >= 0):
            raise ValueError(f"need 0 <= min_range < max_range, got {self.min_range}, {self.max_range}")

    def to_camera(self, points: np.ndarray, view: View) -> np.ndarray:
        """World points ``(N, 3)`` into the view's optical frame ``(N, 3)``."""
        return (np.asarray(points, dtype=np.float64) - view.position) @ view.rotation

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(N, 2)`` (u, v) of optical-frame points (z > 0 assumed)."""
        z = points_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * points_cam[:, 0] / z + self.cx
            v = self.fy * points_cam[:, 1] / z + self.cy
        return np.column_stack([u, v])

    def in_frustum(self, points: np.ndarray, view: View) -> np.ndarray:
        """Boolean mask ``(N,)``: the point projects into the image and lies within range."""
        cam = self.to_camera(points, view)
        uv = self.project(cam)
        dist = np.linalg.norm(cam, axis=1)
        return (
            (cam[:, 2] > 0)
            & (uv[:, 0] >= 0) & (uv[:, 0] < self.width)
            & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
            & (dist <= self.max_range) & (dist >= self.min_range)
        )
