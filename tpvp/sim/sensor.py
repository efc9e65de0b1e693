"""A depth camera as a robot has one: depth images rendered from the true plant, with the errors
of real sensing.

:class:`DepthSensor` renders one depth per pixel (the camera's resolution, its plumb_bob
distortion and range, :func:`tpvp.frames.pixel_rays`) of the plant's surface, then applies:

- **depth noise** (:class:`DepthNoise`): ``stereo``, the error of a stereo camera, growing with
  the square of the depth, ``sigma_z = z^2 * subpixel / (fx * baseline)`` (Intel RealSense D435:
  baseline 0.05 m, subpixel accuracy about 0.08 px; about 0.4 mm at 0.4 m at 1280 x 720), or
  ``constant`` (the simulator's earlier Gaussian noise along the ray), or none;
- **flying pixels** (:class:`FlyingPixels`): a fraction of the valid pixels, drawn among the
  pixels at depth discontinuities (a foreground pixel with a 4-neighbour much farther away or
  without a return), pushed back along their rays by a uniform distance up to the background's
  depth or ``max_push``, as a stereo matcher mixes foreground and background at an edge;
- **dropout**: each valid pixel lost with a probability.

The surface is the plant's own points drawn as small oriented squares (splats: each point's
normal from its 16 nearest neighbours, half-side its distance to the 8th neighbour, capped at a
quarter of the ground-truth voxel or twice the cloud's median such distance, whichever is
larger), so a rendered depth lies within a fraction of a millimetre
of the scanned surface, not on the faces of voxel cubes. In the hemisphere setting the table
plane occludes; its pixels are cleared after the flying pixels are drawn (a robot crops its
workspace), so an edge over the table still throws pixels toward it.

**Pose error** (:class:`PoseError`, :class:`PoseErrorModel`): the pose a robot *believes* a
frame was taken from differs from the true one by a small rigid motion in the camera frame: a
random one per capture (arm accuracy; translation and rotation drawn with the given root mean
square) and a systematic hand-eye offset fixed for a season (exactly the given magnitudes, in a
random direction). The depth is always rendered from the true pose; the frame carries the
believed one.

Everything is seeded: the same seed gives the same frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tpvp.frames import DepthFrame, pixel_rays
from tpvp.sim.camera import Camera
from tpvp.viewspace import View, matrix_to_quaternion

__all__ = [
    "DepthNoise",
    "DepthSensor",
    "FlyingPixels",
    "PoseError",
    "PoseErrorModel",
    "SENSOR_PRESETS",
    "realistic_noise",
    "rotation_vector_matrix",
]


@dataclass(frozen=True)
class DepthNoise:
    """Depth noise of a depth camera.

    ``kind``: ``"none"``; ``"constant"``: Gaussian along the ray with ``std`` metres;
    ``"stereo"``: Gaussian in depth with ``sigma_z = z^2 * subpixel / (fx * baseline)``
    (``baseline`` metres, ``subpixel`` pixels, ``fx`` the camera's focal length in pixels).
    """

    kind: Literal["none", "constant", "stereo"] = "none"
    std: float = 0.0
    baseline: float = 0.05
    subpixel: float = 0.08

    def __post_init__(self) -> None:
        if self.kind not in ("none", "constant", "stereo"):
            raise ValueError(f"noise kind must be 'none', 'constant' or 'stereo', got {self.kind!r}")
        if not (math.isfinite(self.std) and self.std >= 0):
            raise ValueError(f"noise std must be >= 0 metres, got {self.std!r}")
        if not (math.isfinite(self.baseline) and self.baseline > 0):
            raise ValueError(f"stereo baseline must be positive metres, got {self.baseline!r}")
        if not (math.isfinite(self.subpixel) and self.subpixel >= 0):
            raise ValueError(f"stereo subpixel accuracy must be >= 0 pixels, got {self.subpixel!r}")

    def sigma(self, depth: np.ndarray | float, fx: float) -> np.ndarray:
        """Standard deviation of the depth (metres) at ``depth`` metres for focal length ``fx``
        (for ``constant`` the ray's std, the same along the ray and in depth to first order)."""
        z = np.asarray(depth, dtype=np.float64)
        if self.kind == "stereo":
            return z * z * self.subpixel / (fx * self.baseline)
        return np.full_like(z, self.std if self.kind == "constant" else 0.0)


#: Stereo depth noise of the cameras the presets model (vendor data: Intel RealSense D435 and
#: D405 baselines 50 and 18 mm, subpixel accuracy about 0.08 px). The ``paper`` camera is
#: RealSense-like, so it takes the D435's stereo parameters.
SENSOR_PRESETS: dict[str, DepthNoise] = {
    "paper": DepthNoise("stereo", baseline=0.05, subpixel=0.08),
    "realsense_d435": DepthNoise("stereo", baseline=0.05, subpixel=0.08),
    "realsense_d405": DepthNoise("stereo", baseline=0.018, subpixel=0.08),
}


def realistic_noise(camera_name: str) -> DepthNoise:
    """The stereo noise of the camera preset ``camera_name`` (``--sensor realistic``)."""
    try:
        return SENSOR_PRESETS[camera_name]
    except KeyError:
        raise ValueError(f"no realistic sensor model for camera {camera_name!r}; realistic sensing is modelled "
                         f"for the stereo cameras {sorted(SENSOR_PRESETS)}") from None


@dataclass(frozen=True)
class FlyingPixels:
    """Flying pixels at depth discontinuities: ``fraction`` of the valid pixels (at most every
    discontinuity pixel), each pushed back along its ray by U(0, min(background gap, ``max_push``))
    metres; a discontinuity is a 4-neighbour ``jump`` metres farther away or without a return."""

    fraction: float = 0.02
    max_push: float = 0.02
    jump: float = 0.005

    def __post_init__(self) -> None:
        if not 0 <= self.fraction <= 1:
            raise ValueError(f"flying pixel fraction must be in [0, 1], got {self.fraction!r}")
        for name in ("max_push", "jump"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"flying pixels {name} must be positive metres, got {value!r}")


def rotation_vector_matrix(rotvec: np.ndarray) -> np.ndarray:
    """3x3 rotation of a rotation vector (axis * angle, radians; Rodrigues)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


@dataclass(frozen=True)
class PoseError:
    """A rigid pose error: ``translation`` metres and ``rotation`` degrees."""

    translation: float = 0.0
    rotation: float = 0.0

    def __post_init__(self) -> None:
        for name in ("translation", "rotation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"pose error {name} must be >= 0, got {value!r}")

    @classmethod
    def parse(cls, text: str, name: str = "pose error") -> "PoseError":
        """``"MM,DEG"`` (millimetres, degrees), e.g. ``"1,0.25"``."""
        parts = [p.strip() for p in str(text).split(",")]
        try:
            mm, deg = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"{name} must be MM,DEG (millimetres, degrees), e.g. 1,0.25; got {text!r}") from None
        return cls(mm / 1000.0, deg)

    @property
    def zero(self) -> bool:
        return self.translation == 0 and self.rotation == 0

    def random(self, rng: np.random.Generator) -> np.ndarray:
        """4x4 motion with translation ~ N(0, t^2/3 I) and rotation vector ~ N(0, r^2/3 I): the
        given values are the root mean square of the translation's length and the angle."""
        m = np.eye(4)
        if self.zero:
            return m
        m[:3, :3] = rotation_vector_matrix(rng.normal(0.0, math.radians(self.rotation) / math.sqrt(3), 3))
        m[:3, 3] = rng.normal(0.0, self.translation / math.sqrt(3), 3)
        return m

    def fixed(self, rng: np.random.Generator) -> np.ndarray:
        """4x4 motion of exactly this translation and angle, in random directions."""
        m = np.eye(4)
        if self.zero:
            return m
        axis, direction = rng.normal(size=3), rng.normal(size=3)
        m[:3, :3] = rotation_vector_matrix(axis / np.linalg.norm(axis) * math.radians(self.rotation))
        m[:3, 3] = direction / np.linalg.norm(direction) * self.translation
        return m


@dataclass
class PoseErrorModel:
    """The pose a robot reports for a capture: ``true @ hand_eye @ per_capture`` (camera frame).

    ``per_capture`` is drawn anew for every capture; ``hand_eye`` once from ``seed`` (fixed for a
    season: pass the same seed each cycle).
    """

    per_capture: PoseError = field(default_factory=PoseError)
    hand_eye: PoseError = field(default_factory=PoseError)
    seed: int = 0

    def __post_init__(self) -> None:
        self._offset = self.hand_eye.fixed(np.random.default_rng([self.seed, 7]))
        self._rng = np.random.default_rng([self.seed, 11])

    @property
    def zero(self) -> bool:
        return self.per_capture.zero and self.hand_eye.zero

    def believed(self, view: View) -> View:
        """The pose the robot reports for a capture from the true pose ``view``."""
        if self.zero:
            return view
        m = view.matrix @ self._offset @ self.per_capture.random(self._rng)
        return View(view.id, m[:3, 3], matrix_to_quaternion(m[:3, :3]))


def _cell_means(points: np.ndarray, cell: float) -> np.ndarray:
    """Mean of the points of each ``cell``-edge cell (grid anchored at the world origin)."""
    from tpvp.raycast import encode_keys

    codes = encode_keys(np.floor(points / cell).astype(np.int64))
    _, inverse, counts = np.unique(codes, return_inverse=True, return_counts=True)
    sums = np.column_stack([np.bincount(inverse, weights=points[:, i], minlength=len(counts)) for i in range(3)])
    return sums / counts[:, None]


def _mesh(mesh) -> tuple[np.ndarray, np.ndarray]:
    """A mesh's vertices as float32 and triangles as uint32, checked."""
    from tpvp.data.readers import validate_points

    try:
        vertices, triangles = mesh
    except (TypeError, ValueError):
        raise ValueError("mesh must be a pair (vertices (V, 3), triangles (T, 3))") from None
    vertices = validate_points(vertices, "mesh vertices")
    triangles = np.asarray(triangles)
    if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
        raise ValueError(f"mesh triangles must have shape (T, 3), got {triangles.shape}")
    if not np.issubdtype(triangles.dtype, np.integer) or triangles.min() < 0 or triangles.max() >= len(vertices):
        raise ValueError("mesh triangles must be integer indices of the vertices")
    return vertices.astype(np.float32), triangles.astype(np.uint32)


def _box_corners(points: np.ndarray, margin: float) -> np.ndarray:
    """The 8 corners ``(8, 3)`` of the points' bounding box grown by ``margin``."""
    low, high = points.min(axis=0) - margin, points.max(axis=0) + margin
    return np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])


def _splats(points: np.ndarray, cap: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(4N, 3)`` float32 and triangles ``(2N, 3)`` uint32 of one square per point."""
    from tpvp.neighbours import Neighbours

    k = min(16, len(points))
    dist, idx = Neighbours(points).query(points, k=k)
    neighbours = points[idx]
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    a, normal = vectors[:, :, 2], vectors[:, :, 0]
    b = np.cross(normal, a)
    spacing = dist[:, min(8, k - 1)]
    # the cap keeps a splat in a sparse patch of a dense scan from sticking out; a cloud sparse
    # all over (a down-sampled sample) needs splats of its own spacing to render a closed surface
    cap = max(cap, 2.0 * float(np.median(spacing)))
    half = np.minimum(spacing, cap)[:, None]
    half = np.where(half > 0, half, cap)
    vertices = np.stack([points + half * (a + b), points + half * (a - b), points - half * (a + b),
                         points + half * (b - a)], axis=1).reshape(-1, 3)
    base = 4 * np.arange(len(points), dtype=np.int64)[:, None]
    triangles = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return vertices.astype(np.float32), triangles.astype(np.uint32)


class DepthSensor:
    """A depth camera rendering ``points`` (the true plant, ``(N, 3)`` metres, drawn as splats)
    or a triangle ``mesh`` ``(vertices (V, 3) metres, triangles (T, 3) indices)``.

    Parameters (keyword-only after ``points``)
    ------------------------------------------
    mesh: the surface as triangles instead of ``points`` (exactly one of the two).
    camera: intrinsics, distortion and range of the images.
    splat_size: cap on a splat's half-side, metres (default a quarter of the simulator's 2 mm
        ground-truth voxel).
    occluders: optional ``(T, 3, 3)`` triangles (the table) that block rays and return no depth.
    noise: :class:`DepthNoise` (default none).
    flying: :class:`FlyingPixels` or None.
    dropout: probability in [0, 1) that a valid pixel returns nothing.
    seed: seed of the noise, flying pixels and dropout.
    """

    def __init__(self, points: np.ndarray | None = None, *, mesh: tuple[np.ndarray, np.ndarray] | None = None,
                 camera: Camera | None = None, splat_size: float = 0.0005,
                 occluders: np.ndarray | None = None, noise: DepthNoise | None = None,
                 flying: FlyingPixels | None = None, dropout: float = 0.0, seed: int = 0):
        import open3d as o3d  # heavy import: only when a sensor is built

        from tpvp.data.readers import validate_points

        if (points is None) == (mesh is None):
            raise ValueError("give the surface as exactly one of points or mesh")
        if not (math.isfinite(splat_size) and splat_size > 0):
            raise ValueError(f"splat_size must be positive metres, got {splat_size!r}")
        if not 0 <= dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {dropout!r}")
        self.camera = camera or Camera()
        self.noise = noise or DepthNoise()
        self.flying = flying
        self.dropout = float(dropout)
        if mesh is not None:
            vertices, triangles = _mesh(mesh)
            self._corners = _box_corners(vertices.astype(np.float64), 0.0)
        else:
            points = _cell_means(validate_points(points, "plant points"), splat_size / 2.0)
            vertices, triangles = _splats(points, splat_size)  # no denser than the splats need
            self._corners = _box_corners(points, splat_size)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._plant = self._scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
        if occluders is not None:
            occ = np.asarray(occluders, dtype=np.float32).reshape(-1, 3)
            self._scene.add_triangles(o3d.core.Tensor(occ), o3d.core.Tensor(np.arange(len(occ), dtype=np.uint32).reshape(-1, 3)))
        self._o3d = o3d
        self._rng = np.random.default_rng(seed)

    def render(self, view: View) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ``(depth (H, W) float32 metres, plant (H, W) bool)`` from ``view``: the
        first surface along every pixel's ray, 0 outside the range; ``plant`` marks pixels whose
        first hit is the plant (not an occluder). Only the pixels within the image box of the
        plant's bounding box are cast (the rest see no plant)."""
        height, width = self.camera.height, self.camera.width
        depth = np.zeros((height, width), dtype=np.float32)
        plant = np.zeros((height, width), dtype=bool)
        rows, cols = self._image_box(view)
        if rows.stop <= rows.start or cols.stop <= cols.start:
            return depth, plant
        rays = pixel_rays(self.camera)[rows, cols].reshape(-1, 3).astype(np.float64)
        directions = rays @ view.rotation.T
        origins = np.broadcast_to(view.position, directions.shape)
        cast = self._scene.cast_rays(self._o3d.core.Tensor(np.hstack([origins, directions]).astype(np.float32)))
        t = cast["t_hit"].numpy().astype(np.float64)  # depth: the rays have z = 1 in the optical frame
        hit = np.isfinite(t)
        length = t * np.linalg.norm(rays, axis=1)
        hit &= (length >= self.camera.min_range) & (length <= self.camera.max_range)
        shape = (rows.stop - rows.start, cols.stop - cols.start)
        depth[rows, cols] = np.where(hit, t, 0.0).astype(np.float32).reshape(shape)
        plant[rows, cols] = (hit & (cast["geometry_ids"].numpy() == self._plant)).reshape(shape)
        return depth, plant

    def _image_box(self, view: View) -> tuple[slice, slice]:
        """Pixel rows and columns that can see the plant: the image box of the projected corners
        of its bounding box, two pixels wider (the whole image when a corner is behind the camera
        or the lens distorts)."""
        full = slice(0, self.camera.height), slice(0, self.camera.width)
        cam = self.camera.to_camera(self._corners, view)
        if self.camera.distorted or (cam[:, 2] <= 1e-9).any():
            return full
        uv = self.camera.project(cam)
        low = np.floor(uv.min(axis=0)).astype(int) - 2
        high = np.ceil(uv.max(axis=0)).astype(int) + 3
        return (slice(max(0, low[1]), min(self.camera.height, high[1])),
                slice(max(0, low[0]), min(self.camera.width, high[0])))

    def capture(self, view: View, *, reported: View | None = None) -> DepthFrame:
        """The frame a robot records from the true pose ``view``: the rendered depth with noise,
        flying pixels and dropout, carrying the ``reported`` (believed) pose, default ``view``."""
        depth, plant = self.render(view)
        depth = self._corrupt(depth)
        depth[~plant] = 0.0
        if not (depth > 0).any():
            raise ValueError(f"view {view.id!r} sees no part of the plant within the camera's range")
        pose = reported or view
        return DepthFrame(depth, self.camera, View(view.id, pose.position, pose.orientation), view.id)

    def _corrupt(self, depth: np.ndarray) -> np.ndarray:
        valid = depth > 0
        out = depth.astype(np.float64)
        if self.flying is not None and self.flying.fraction > 0:
            out = self._fly(out, valid)
        if self.noise.kind != "none":
            sigma = self.noise.sigma(out[valid], self.camera.fx)
            out[valid] += self._rng.normal(size=int(valid.sum())) * sigma
        if self.dropout > 0:
            out[valid & (self._rng.random(depth.shape) < self.dropout)] = 0.0
        out[out < 0] = 0.0
        return out.astype(np.float32)

    def _fly(self, depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Push a fraction of the discontinuity pixels back toward their background."""
        jump = self.flying.jump
        padded = np.pad(np.where(valid, depth, np.inf), 1, constant_values=np.inf)
        shifted = [padded[1:-1, :-2], padded[1:-1, 2:], padded[:-2, 1:-1], padded[2:, 1:-1]]
        behind = np.stack(shifted) - depth[None]  # how much farther each 4-neighbour is
        edge = valid & (behind > jump).any(axis=0)
        candidates = np.flatnonzero(edge)
        count = min(len(candidates), int(round(self.flying.fraction * valid.sum())))
        if count == 0:
            return depth
        chosen = self._rng.choice(candidates, size=count, replace=False)
        gap = np.where(behind > jump, behind, 0.0).reshape(4, -1)[:, chosen].max(axis=0)
        gap = np.minimum(np.where(np.isfinite(gap), gap, self.flying.max_push), self.flying.max_push)
        out = depth.reshape(-1).copy()
        out[chosen] += self._rng.random(count) * gap
        return out.reshape(depth.shape)
