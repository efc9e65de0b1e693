"""One surface from a cycle's depth frames: pose refinement and TSDF fusion.

A robot's frames disagree: each pose is off by a few millimetres and a fraction of a degree
(arm accuracy, hand-eye calibration), stereo depth is noisy and throws flying pixels at edges. A
union of their points keeps every error as thickness (a leaf seen by five displaced views
becomes five leaves); :func:`fuse_frames` makes one surface of them instead, in four steps:

1. **clean** each frame: depths outside the camera's range go, and so does every pixel at a
   depth discontinuity (a 4-neighbour more than ``edge_sigmas`` noise deviations, or
   ``edge_footprints`` pixel footprints, nearer or farther): flying pixels live there; the rim
   of a silhouette (pixels beside a missing return) goes too, except where the structure is
   one or two pixels wide (a seedling's leaf at 0.4 m) and the rim is all there is of it;
2. **refine the poses**: all frames are aligned to each other at once (multi-view
   point-to-plane alignment, coarse to fine: one linear system over every frame's small motion
   per iteration), each frame's correction held near zero by a prior on the pose error, so the
   model stays where the reported poses put it on average instead of being chained to one
   frame's error; a correction that fits too few points or exceeds the plausible pose error is
   refused and the reported pose kept;
3. **integrate** the frames at their refined poses into a truncated signed distance field
   (open3d's ``VoxelBlockGrid``; voxel ``voxel_size``, truncation ``truncation`` voxels or
   ``truncation_sigmas`` noise deviations at the frame's median depth, whichever is larger; a
   small truncation keeps the two sides of a thin leaf from cancelling each other);
4. **extract** the zero crossing as points, drop the isolated ones, and average them on a
   ``output_voxel`` grid: one point per occupied cell on the surface, not on the cell's centre.

Every length of the plant's geometry is for a plant of 0.12 m radius (plant scale 1) and is
multiplied by the plant scale (:mod:`tpvp.scale`); the alignment's correspondence distances are
floored by the depth noise (a seedling's scaled lengths fall below it), and the plausible pose
error by a few millimetres (a robot's error does not shrink with the plant). The depth noise
(:class:`~tpvp.sim.sensor.DepthNoise`) sets the edge test and the truncation; its default is the
RealSense D435's stereo noise.

The result (:class:`FusedModel`) carries the signals a robot can act on: each frame's pose
correction (mm, degrees) and whether it was applied, and the fused surface's residual
thickness (root mean square distance of the frames' points to the fused surface).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from threadpoolctl import threadpool_limits

from tpvp.frames import DepthFrame, pixel_rays, valid_mask
from tpvp.scale import PAPER_PLANT_RADIUS, PlantScale, check_plant_scale
from tpvp.viewspace import View, matrix_to_quaternion

__all__ = ["FusionConfig", "FrameFusion", "FusedModel", "fuse_frames", "frame_normals", "pose_difference"]


class FusionConfig(BaseModel):
    """Settings of :func:`fuse_frames`; lengths in metres at plant scale 1 (times the plant scale)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant_scale: PlantScale = Field(
        "auto", description="Plant scale s of the lengths below: a number, or 'auto' = the cleaned frames' "
        "points' largest distance from their centroid / 0.12 m (tpvp.scale; the flying pixels are cleaned away first)."
    )
    voxel_size: float = Field(0.0005, gt=0, description="TSDF voxel edge, metres at s = 1.")
    truncation: float = Field(2.0, gt=0, description="TSDF truncation, voxels (at least `truncation_sigmas` "
                              "depth noise deviations at the frame's median depth).")
    truncation_sigmas: float = Field(3.0, ge=0, description="Lower bound of the truncation, in depth noise deviations.")
    output_voxel: float = Field(0.002, gt=0, description="The fused cloud has one point per occupied cell of "
                                "this edge (the points' mean), metres at s = 1.")
    edge_sigmas: float = Field(4.0, gt=0, description="A pixel whose 4-neighbour differs by more than this many "
                               "depth noise deviations (and `edge_footprints`) is a discontinuity and dropped.")
    edge_footprints: float = Field(2.5, gt=0, description="... and by more than this many pixel footprints "
                                   "(depth / fx), so tilted surfaces are kept.")
    refine_poses: bool = Field(True, description="Align each frame to the others before integrating it.")
    icp_distances: tuple[float, ...] = Field(
        (0.03, 0.015, 0.008, 0.004, 0.0015), min_length=1, description="Correspondence distances of the "
        "coarse-to-fine point-to-plane ICP stages, metres at s = 1.")
    icp_iterations: int = Field(8, ge=1, le=200, description="Most Gauss-Newton iterations of each coarse ICP stage (it stops once it settles).")
    icp_noise_sigmas: float = Field(3.0, ge=0, description="No ICP correspondence distance is shorter than this "
                                    "many depth noise deviations at the frames' median depth "
                                    "(a seedling's plant-scaled lengths fall below the noise).")
    icp_fine_iterations: int = Field(2, ge=1, le=200, description="Gauss-Newton iterations of the finest ICP stage.")
    icp_points: int = Field(250, ge=50, description="Fewest points of each frame an ICP stage uses (the coarsest; "
                            "each finer stage twice as many, up to icp_fine_points; a pixel grid sample).")
    icp_fine_points: int = Field(1500, ge=100, description="Points of each frame used by the finest ICP stage.")
    min_fitness: float = Field(0.3, ge=0, le=1, description="A correction is applied only when this fraction of the "
                               "frame's points find a partner within the finest ICP distance.")
    max_translation: float = Field(0.02, gt=0, description="A larger correction is refused, metres at s = 1 ...")
    min_max_translation: float = Field(0.005, gt=0, description="... and never below this many metres, whatever the "
                                       "plant (a robot's pose error does not shrink with a seedling).")
    max_rotation_deg: float = Field(5.0, gt=0, description="A larger correction is refused, degrees.")
    min_cell_points: int = Field(1, ge=1, description="An output cell is kept when at least this many of the "
                                 "frames' points that agree with the fused surface fall in it (isolated flying "
                                 "pixels do not make surface).")
    depth_baseline: float = Field(0.05, gt=0, description="Stereo baseline of the depth noise model, metres "
                                  "(RealSense D435: 0.05).")
    depth_subpixel: float = Field(0.08, ge=0, description="Stereo subpixel accuracy of the noise model, pixels "
                                  "(sigma_z = z^2 subpixel / (fx baseline); 0 = noise-free frames).")

    def sigma(self, depth: np.ndarray | float, fx: float) -> np.ndarray:
        """Depth noise deviation (metres) at ``depth`` for focal length ``fx``."""
        z = np.asarray(depth, dtype=np.float64)
        return z * z * self.depth_subpixel / (fx * self.depth_baseline)


@dataclass(frozen=True)
class FrameFusion:
    """One frame's part in a fusion: its refined pose and the correction from the reported one.

    ``translation_mm`` and ``rotation_deg`` are the correction applied (zero when refused or not
    refined); ``fitness`` the fraction of its sample points within the finest ICP distance of the
    other frames after alignment; ``rmse_mm`` their root mean square distance; ``refined``
    whether the correction was applied; ``points`` the valid pixels integrated.
    """

    index: int
    view_id: str | None
    pose: View
    translation_mm: float
    rotation_deg: float
    fitness: float
    rmse_mm: float
    refined: bool
    points: int

    def summary(self) -> dict:
        return {"index": self.index, "view_id": self.view_id, "pose": self.pose.summary(),
                "translation_mm": float(self.translation_mm), "rotation_deg": float(self.rotation_deg),
                "fitness": float(self.fitness), "rmse_mm": float(self.rmse_mm), "refined": bool(self.refined),
                "points": int(self.points)}


@dataclass(frozen=True, eq=False)
class FusedModel:
    """The fused surface of a cycle's frames (:func:`fuse_frames`).

    Attributes:
        points: ``(K, 3)`` float64 metres, one point per occupied ``output_voxel`` cell on the
            surface: the cycle's observation and, at its end, the plant's next prior.
        vertices, triangles: the surface as a triangle mesh (``(V, 3)`` float64 metres,
            ``(T, 3)`` int64), marching cubes of the distance field.
        frames: per frame, its refined pose and correction.
        thickness: residual thickness, metres: root mean square distance of the frames' sample
            points (at their refined poses) to the fused surface.
        plant_scale: the plant scale s the lengths were multiplied by.
        seconds: wall-clock seconds of ``clean``, ``refine``, ``integrate``, ``extract`` and ``total``.
        flags: ``"pose_refinement_refused"`` when a frame's correction was refused (or a frame
            kept too few points to be aligned); ``"no_tsdf_surface"`` when the field held no
            surface and the points are the cell means of the kept measurements.
    """

    points: np.ndarray
    vertices: np.ndarray
    triangles: np.ndarray
    frames: tuple[FrameFusion, ...]
    thickness: float
    plant_scale: float
    seconds: dict[str, float]
    flags: tuple[str, ...] = ()

    @property
    def poses(self) -> tuple[View, ...]:
        return tuple(f.pose for f in self.frames)

    def corrections(self) -> tuple[np.ndarray, np.ndarray]:
        """``(translation_mm (F,), rotation_deg (F,))`` of the frames."""
        return (np.array([f.translation_mm for f in self.frames]), np.array([f.rotation_deg for f in self.frames]))

    def summary(self) -> dict:
        """Plain, JSON-ready data: the counts, the signals and each frame's correction."""
        t, r = self.corrections()
        return {"points": int(len(self.points)), "mesh_vertices": int(len(self.vertices)),
                "mesh_triangles": int(len(self.triangles)), "thickness_mm": float(self.thickness * 1e3),
                "plant_scale": float(self.plant_scale),
                "pose_correction_mm": {"mean": _mean(t), "max": _max(t)},
                "pose_correction_deg": {"mean": _mean(r), "max": _max(r)},
                "frames": [f.summary() for f in self.frames], "seconds": {k: float(v) for k, v in self.seconds.items()},
                "flags": list(self.flags)}


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if len(values) else 0.0


def _max(values: np.ndarray) -> float:
    return float(values.max()) if len(values) else 0.0


# -- 1. clean -----------------------------------------------------------------------------


@dataclass
class _Frame:
    """A cleaned frame: its depth on the pinhole grid, the mask kept and a sample with normals."""

    index: int
    frame: DepthFrame
    depth: np.ndarray  # float32 depth of the pixels in `box`, 0 where dropped
    sample: np.ndarray  # (S, 3) optical-frame points for the alignment
    normals: np.ndarray  # (S, 3) optical-frame unit normals, facing the camera
    pose: np.ndarray  # 4x4 current estimate optical -> world
    reported: np.ndarray  # 4x4 reported pose
    box: tuple[slice, slice]  # the image's rows and columns holding every kept pixel
    median: float  # median kept depth, metres (0 when none is kept)
    measured: np.ndarray | None = None  # (K, 3) world points of the kept pixels (after refinement)

    @property
    def kept(self) -> int:
        return int((self.depth > 0).sum())

    def full_depth(self) -> np.ndarray:
        """The kept depths as a whole image."""
        out = np.zeros_like(self.frame.depth)
        out[self.box] = self.depth
        return out


def _discontinuities(depth: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """The pixels to drop at depth discontinuities.

    Every pixel with a 4-neighbour whose depth differs by more than ``threshold`` (both sides
    of a jump: flying pixels sit on one side or the other). A pixel beside a missing return (the
    silhouette's rim) is dropped only where the structure has an inside: a kept pixel among its
    8-neighbours with all four 4-neighbours present. A leaf or stem one or two pixels wide has no
    inside and keeps its rim, which is then all there is of it.
    """
    padded = np.pad(depth, 1, constant_values=0.0)
    jump = np.zeros(depth.shape, dtype=bool)
    rim = np.zeros(depth.shape, dtype=bool)
    for neighbour in (padded[1:-1, :-2], padded[1:-1, 2:], padded[:-2, 1:-1], padded[2:, 1:-1]):
        rim |= neighbour <= 0
        jump |= (neighbour > 0) & (np.abs(neighbour - depth) > threshold)
    valid = depth > 0
    inside = np.pad(valid & ~rim & ~jump, 1, constant_values=False)
    near_inside = np.zeros(depth.shape, dtype=bool)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            near_inside |= inside[dr:dr + depth.shape[0], dc:dc + depth.shape[1]]
    return valid & (jump | (rim & near_inside))


def frame_normals(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals ``(H, W, 3)`` of an organised optical-frame point image ``(H, W, 3)`` from
    central differences, facing the camera, and the mask where they exist (all four neighbours)."""
    dx = np.zeros_like(points)
    dy = np.zeros_like(points)
    dx[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dy[1:-1] = points[2:] - points[:-2]
    normals = np.cross(dx, dy)
    length = np.linalg.norm(normals, axis=-1)
    ok = length > 0
    normals[ok] /= length[ok][:, None]
    flip = np.einsum("...i,...i->...", normals, points) > 0
    normals[flip] *= -1.0
    return normals, ok


def _bbox(mask: np.ndarray) -> tuple[slice, slice]:
    """Row and column slices of the smallest box holding every True pixel of ``mask``."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return slice(0, 0), slice(0, 0)
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def _clean(index: int, frame: DepthFrame, config: FusionConfig, icp_points: int) -> _Frame:
    camera = frame.camera
    box = _bbox(frame.depth > 0)  # every step below works on the box of the valid pixels
    raw = frame.depth[box]
    rays = pixel_rays(camera)[box]
    depth = np.where(valid_mask(raw, camera, rays), raw, 0.0).astype(np.float32)
    threshold = np.maximum(config.edge_sigmas * config.sigma(depth, camera.fx),
                           config.edge_footprints * depth / camera.fx)
    depth[_discontinuities(depth, threshold)] = 0.0
    valid = depth > 0
    count = int(valid.sum())
    stride = max(1, int(math.sqrt(count / icp_points))) if count else 1
    pick = np.zeros_like(valid)
    pick[::stride, ::stride] = True
    rows, cols = np.nonzero(pick & valid)
    sample, normals = _sample_normals(rays, depth, rows, cols)
    median = float(np.median(depth[valid])) if count else 0.0
    kept = _bbox(valid)
    box = (slice(kept[0].start + box[0].start, kept[0].stop + box[0].start),
           slice(kept[1].start + box[1].start, kept[1].stop + box[1].start))
    return _Frame(index, frame, np.ascontiguousarray(depth[kept]), sample, normals, frame.matrix, frame.matrix,
                  box, median)


#: A sample point's normal is fitted to the valid pixels within this many pixels of it.
NORMAL_RADIUS = 2


def _sample_normals(rays: np.ndarray, depth: np.ndarray, rows: np.ndarray,
                    cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Optical-frame points and camera-facing normals at pixels ``(rows, cols)``: each normal is
    the least-squares plane of the valid pixels of its ``2 NORMAL_RADIUS + 1`` square (noisy
    stereo depth makes a two-pixel difference's normal tens of degrees off); samples with fewer
    than half the square valid are dropped."""
    if len(rows) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    h = NORMAL_RADIUS
    offsets = np.arange(-h, h + 1)
    r = np.clip(rows[:, None, None] + offsets[None, :, None], 0, depth.shape[0] - 1)
    c = np.clip(cols[:, None, None] + offsets[None, None, :], 0, depth.shape[1] - 1)
    z = depth[r, c].astype(np.float64)  # (S, k, k)
    patch = rays[r, c].astype(np.float64) * z[..., None]
    valid = (z > 0).reshape(len(rows), -1)
    patch = patch.reshape(len(rows), -1, 3)
    counts = valid.sum(axis=1)
    keep = (counts >= (2 * h + 1) ** 2 // 2) & (depth[rows, cols] > 0)
    patch, valid, counts = patch[keep], valid[keep], counts[keep]
    mean = (patch * valid[..., None]).sum(axis=1) / counts[:, None]
    centred = (patch - mean[:, None, :]) * valid[..., None]
    n = np.linalg.eigh(np.einsum("ski,skj->sij", centred, centred))[1][:, :, 0]
    p = rays[rows[keep], cols[keep]].astype(np.float64) * depth[rows[keep], cols[keep]][:, None]
    flip = np.einsum("ij,ij->i", n, p) > 0
    n[flip] *= -1.0
    return p, n


# -- 2. refine ----------------------------------------------------------------------------


def _transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def _cloud(points: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def _world(f: _Frame) -> tuple[np.ndarray, np.ndarray]:
    return _transform(f.pose, f.sample), f.normals @ f.pose[:3, :3].T


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (metres, of the camera centre) and rotation (degrees) between two 4x4 poses."""
    t = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
    rel = a[:3, :3].T @ b[:3, :3]
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1.0) / 2.0))))
    return t, angle


def _skew_rows(a: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``a x n`` row-wise: the rotation part of the point-to-plane Jacobian."""
    return np.cross(a, n)


def _refine(frames: list[_Frame], config: FusionConfig, scale: float) -> dict[int, tuple[float, float, bool]]:
    """Joint multi-view alignment of every frame to all the others (point-to-plane), with each
    frame's correction held near zero by the pose error's prior, coarse to fine.

    Each iteration pairs every sample point with the nearest sample point of another frame
    (within the stage's distance, normals within 60 degrees of each other, or of opposite sides
    of one thin sheet), linearises the
    point-to-plane residuals in each frame's small world motion about the frames' centroid
    (rotation w, translation t) and solves one 6F x 6F system; the prior term
    ``|t_i|^2 / sigma_t^2 + |w_i|^2 / sigma_w^2`` on each frame's total correction fixes the
    motion all frames could share, so the model stays where the reported poses put it on average.
    The prior holds each frame's *camera* still, as the errors come: its rotation and the
    motion of its optical centre (a rotation of the camera about its own centre, the
    commonest error, moves the plant by millimetres but the camera centre not at all). The
    coarse stages use ``icp_points`` points per frame, the finest ``icp_fine_points``.
    Returns per frame index ``(fitness, rmse, refined)``; poses are updated in place.
    """
    usable = [f for f in frames if len(f.sample) >= 10]
    quality = {f.index: (math.nan, math.nan, False) for f in frames}
    if len(usable) < 2:
        return quality
    count = len(usable)
    centre = np.vstack([_transform(f.reported, f.sample) for f in usable]).mean(axis=0)
    prior = _pose_prior([f.reported[:3, 3] - centre for f in usable], config, scale)
    # no alignment length goes below what the depth noise lets two frames agree on
    floor = config.icp_noise_sigmas * float(np.median([config.sigma(f.median, f.frame.camera.fx) for f in usable]))
    lengths = _Lengths(max(config.icp_distances[-1] * scale, floor), THIN * scale)
    total = np.zeros((count, 6))  # accumulated correction per frame (w, t), world, about centre
    stages = len(config.icp_distances)
    with threadpool_limits(1, user_api="blas"):  # threads cost more than they save on 6F x 6F
        for stage, distance in enumerate(config.icp_distances):
            fine = stage == stages - 1
            # each coarser stage samples half as densely, down to icp_points per frame
            points = max(config.icp_points, config.icp_fine_points >> (stages - 1 - stage))
            step = max(1, config.icp_fine_points // points)
            _iterate(usable, step, max(distance * scale, floor), centre, prior, total, lengths,
                     config.icp_fine_iterations if fine else config.icp_iterations, 0.0 if fine else SETTLE)
    points, normals, labels = _level(usable, 1)
    final = _pairs(points, normals, labels, lengths.fine, lengths.thin)
    for i, f in enumerate(usable):
        own = labels == i
        fitness, rmse = 0.0, math.nan
        if final is not None:
            a, b, _ = final
            mine = own[a]
            fitness = float(mine.sum()) / float(own.sum())
            if mine.any():
                r = np.einsum("ij,ij->i", normals[b[mine]], points[a[mine]] - points[b[mine]])
                rmse = float(np.sqrt(np.mean(r ** 2)))
        accepted = fitness >= config.min_fitness and _plausible_pose(f.reported, f.pose, config, scale)
        if not accepted:
            f.pose = f.reported.copy()
        quality[f.index] = (fitness, rmse, accepted)
    return quality


def _pose_prior(levers: list[np.ndarray], config: FusionConfig, scale: float) -> np.ndarray:
    """Block-diagonal ``(6F, 6F)`` information of the prior on each frame's correction ``(w, t)``
    (a world motion about the frames' centroid): ``|w|^2 / sigma_w^2 + |t + w x v|^2 / sigma_t^2``
    with ``v`` the camera centre relative to the centroid, so ``t + w x v`` is how far the
    camera centre moves; the sigmas are a quarter of the largest plausible correction."""
    sigma_t, sigma_w = _translation_bound(config, scale) / 4.0, math.radians(config.max_rotation_deg) / 4.0
    weights = np.diag(np.r_[np.full(3, 1.0 / sigma_w ** 2), np.full(3, 1.0 / sigma_t ** 2)])
    out = np.zeros((6 * len(levers), 6 * len(levers)))
    for i, v in enumerate(levers):
        a = np.eye(6)
        a[3:, :3] = -np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])  # w x v = -[v]x w
        out[6 * i:6 * i + 6, 6 * i:6 * i + 6] = a.T @ weights @ a
    return out


def _level(frames: list[_Frame], step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every ``step``-th sample point of each frame at its current pose: world points, normals
    and the frame's position in ``frames`` as label."""
    points = np.vstack([_transform(f.pose, f.sample[::step]) for f in frames])
    normals = np.vstack([f.normals[::step] @ f.pose[:3, :3].T for f in frames])
    labels = np.concatenate([np.full(len(f.sample[::step]), i) for i, f in enumerate(frames)])
    return points, normals, labels


#: Two sides of a surface closer than this are one thin sheet (a leaf) in the alignment, metres
#: at plant scale 1.
THIN = 0.0005

#: The weight of one frame's sample points in the joint alignment, in independent measurements
#: of the finest ICP distance's half (the points without a partner in another frame weigh nothing).
EFFECTIVE_PAIRS = 200.0

#: A coarse ICP stage ends once its last step moved no point by more than this fraction of the
#: stage's correspondence distance.
SETTLE = 0.02


def _largest_motion(delta: np.ndarray, frames: list[_Frame], centre: np.ndarray) -> float:
    """How far the step ``delta`` moved the farthest-moved sample point of any frame, metres (a
    bound: each frame's rotation times its samples' reach from the centre, plus its shift)."""
    reach = np.array([np.linalg.norm(_transform(f.pose, f.sample) - centre, axis=1).max() for f in frames])
    return float(np.max(np.linalg.norm(delta[:, :3], axis=1) * reach + np.linalg.norm(delta[:, 3:], axis=1)))


@dataclass(frozen=True)
class _Lengths:
    """The alignment's fixed lengths, metres: the finest correspondence distance (plant-scaled,
    floored by the depth noise) and the thin-sheet gap (plant-scaled)."""

    fine: float
    thin: float


def _iterate(usable: list[_Frame], step: int, limit: float, centre: np.ndarray, prior: np.ndarray,
             total: np.ndarray, lengths: _Lengths, iterations: int, settle: float = 0.0) -> None:
    """One stage of :func:`_refine`'s Gauss-Newton iterations (at most ``iterations``; a coarse
    stage stops once no point moves more than ``settle`` times its correspondence distance);
    poses and ``total`` updated in place."""
    count = len(usable)
    precision = 1.0 / (0.5 * lengths.fine) ** 2  # of a point-to-plane residual
    for _ in range(iterations):
        points, normals, labels = _level(usable, step)
        pairs = _pairs(points, normals, labels, limit, lengths.thin)
        if pairs is None:
            return
        a, b, weight = pairs
        # a frame's points count as EFFECTIVE_PAIRS independent measurements together (they are
        # neither independent nor equally many), so a frame that overlaps the others little
        # weighs little, and the prior still holds the motions its surface leaves free (sliding
        # along a leaf, turning a round fruit)
        per_frame = np.bincount(labels, minlength=count).astype(np.float64)
        weight = weight * precision * EFFECTIVE_PAIRS / per_frame[labels[a]]
        delta = _solve(points, normals, labels, a, b, weight, centre, count, prior, total)
        for i, f in enumerate(usable):
            f.pose = _motion(delta[i], centre) @ f.pose
        total += delta
        if _largest_motion(delta, usable, centre) < settle * limit:
            return  # settled at this stage's resolution: the next, finer stage goes on


def _pairs(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, limit: float, thin: float):
    """Each point's nearest point of another frame (among its 8 nearest) within ``limit`` whose
    normal points the same way within 60 degrees, or the opposite way within 60 degrees and no
    more than ``thin`` off its plane: ``(indices a, partners b, Huber weights)``, or None."""
    from tpvp.neighbours import Neighbours

    dist, idx = Neighbours(points).query(points, k=min(8, len(points)), distance_upper_bound=limit)
    found = dist <= limit  # the bound prunes the search; the missing come back as index len(points)
    idx = np.where(found, idx, 0)
    other = found & (labels[idx] != labels[:, None])
    first = np.argmax(other, axis=1)
    has = other[np.arange(len(points)), first]
    a = np.flatnonzero(has)
    b = idx[a, first[has]]
    # normals face their cameras: two views of one side of a surface pair up; views of the two
    # sides pair up only where the sides coincide (a thin leaf), so the two sides of a stem (a
    # few millimetres apart) never pull together
    cos = np.einsum("ij,ij->i", normals[a], normals[b])
    gap = np.abs(np.einsum("ij,ij->i", normals[b], points[a] - points[b]))
    keep = (cos > 0.5) | ((cos < -0.5) & (gap <= thin))
    a, b = a[keep], b[keep]
    if len(a) < 6:
        return None
    r = np.einsum("ij,ij->i", normals[b], points[a] - points[b])
    scale = max(1.4826 * float(np.median(np.abs(r))), 1e-9)
    weight = 1.0 / np.maximum(1.0, np.abs(r) / (2.0 * scale))  # Huber
    return a, b, weight


def _solve(points, normals, labels, a, b, weight, centre, count, prior, total) -> np.ndarray:
    """The joint Gauss-Newton step ``(F, 6)`` (w, t per frame) of the point-to-plane residuals
    ``n_b . (p_a - p_b)`` and the prior on each frame's total correction.

    Each residual involves two frames, so the normal equations are assembled per pair of
    frames: one 12 x 12 product for all the residuals of a pair, added to its four blocks."""
    n = normals[b]
    r = np.einsum("ij,ij->i", n, points[a] - points[b])
    jac = np.hstack([_skew_rows(points[a] - centre, n), n, -_skew_rows(points[b] - centre, n), -n])
    la, lb = labels[a], labels[b]
    key = la * count + lb
    order = np.argsort(key, kind="stable")
    key, jac, r, weight = key[order], jac[order], r[order], weight[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    h = np.zeros((count, 6, count, 6))
    g = np.zeros((count, 6))
    weighted = jac * weight[:, None]
    for start, stop in zip(starts, np.r_[starts[1:], len(key)]):
        i, j = divmod(int(key[start]), count)
        block = weighted[start:stop].T @ jac[start:stop]  # (12, 12)
        h[i, :, i, :] += block[:6, :6]
        h[j, :, j, :] += block[6:, 6:]
        h[i, :, j, :] += block[:6, 6:]
        h[j, :, i, :] += block[6:, :6]
        step = weighted[start:stop].T @ r[start:stop]
        g[i] += step[:6]
        g[j] += step[6:]
    h = h.reshape(6 * count, 6 * count) + prior
    g = g.reshape(-1) + prior @ total.reshape(-1)
    return np.linalg.solve(h, -g).reshape(count, 6)


def _motion(delta: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """4x4 world motion: rotation vector ``delta[:3]`` about ``centre``, then ``delta[3:]``."""
    from tpvp.sim.sensor import rotation_vector_matrix

    m = np.eye(4)
    rot = rotation_vector_matrix(delta[:3])
    m[:3, :3] = rot
    m[:3, 3] = centre + delta[3:] - rot @ centre
    return m


def _translation_bound(config: FusionConfig, scale: float) -> float:
    """The largest plausible translation of a correction, metres."""
    return max(config.max_translation * scale, config.min_max_translation)


def _plausible_pose(reported: np.ndarray, pose: np.ndarray, config: FusionConfig, scale: float) -> bool:
    """The refined pose stays within the plausible error of the reported one."""
    t, r = pose_difference(reported, pose)
    return t <= _translation_bound(config, scale) and r <= config.max_rotation_deg


# -- 3-4. integrate and extract -----------------------------------------------------------


def _integrate(frames: list[_Frame], config: FusionConfig, scale: float):
    import open3d as o3d

    core = o3d.core
    voxel = config.voxel_size * scale
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"), attr_dtypes=(core.float32, core.float32), attr_channels=((1), (1)),
        voxel_size=voxel, block_resolution=8, block_count=_block_count(frames, voxel))
    for f in frames:
        camera = f.frame.camera
        if f.median <= 0:
            continue
        depth, intrinsic = _pinhole(f, camera)
        trunc = max(config.truncation, config.truncation_sigmas * float(config.sigma(f.median, camera.fx)) / voxel)
        extrinsic = core.Tensor(np.linalg.inv(f.pose), core.float64)
        image = o3d.t.geometry.Image(core.Tensor(depth))
        depth_max = float(depth.max()) * 1.01
        try:
            blocks = grid.compute_unique_block_coordinates(image, intrinsic, extrinsic, 1.0, depth_max,
                                                           trunc_voxel_multiplier=trunc)
        except RuntimeError:  # no block touched: nothing of this frame to integrate
            continue
        grid.integrate(blocks, image, intrinsic, extrinsic, 1.0, depth_max, trunc_voxel_multiplier=trunc)
    return grid


def _block_count(frames: list[_Frame], voxel: float) -> int:
    """Initial capacity of the voxel block hash map: the blocks the frames' samples fall in, with
    room for the truncation band and the pixels between samples (it grows if needed)."""
    from tpvp.raycast import encode_keys

    samples = [_transform(f.pose, f.sample) for f in frames if len(f.sample)]
    if not samples:
        return 1000
    blocks = len(np.unique(encode_keys(np.floor(np.vstack(samples) / (8 * voxel)).astype(np.int64))))
    return int(max(1000, 4 * blocks))


def _pinhole(f: _Frame, camera):
    """The frame's depth on the undistorted pinhole grid of its camera (nearest pixel), cropped to
    its kept pixels, and the intrinsic matrix of the crop as an open3d tensor."""
    import open3d as o3d

    if camera.distorted:
        depth = _undistorted_depth(f.full_depth(), camera)
        rows, cols = _bbox(depth > 0)
        depth = depth[rows, cols]
    else:
        depth, (rows, cols) = f.depth, f.box
    k = np.array([[camera.fx, 0.0, camera.cx - cols.start], [0.0, camera.fy, camera.cy - rows.start],
                  [0.0, 0.0, 1.0]])
    return np.ascontiguousarray(depth, dtype=np.float32), o3d.core.Tensor(k, o3d.core.float64)


def _undistorted_depth(depth: np.ndarray, camera) -> np.ndarray:
    """Resample a distorted depth image onto the pinhole grid (depth along z is unchanged by
    the lens; nearest pixel, so no depth is blended across an edge)."""
    height, width = depth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x, y = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy
    xd, yd = camera._distort(x, y)  # noqa: SLF001 - the camera's own distortion model
    ud = np.rint(xd * camera.fx + camera.cx).astype(np.int64)
    vd = np.rint(yd * camera.fy + camera.cy).astype(np.int64)
    inside = (ud >= 0) & (ud < width) & (vd >= 0) & (vd < height)
    out = np.zeros_like(depth)
    out[inside] = depth[vd[inside], ud[inside]]
    return out


def _extract(grid, frames: list[_Frame], config: FusionConfig, scale: float):
    """``(fused points, mesh vertices, mesh triangles, no_field)``.

    The distance field's zero crossing is the consensus of the frames: it decides where surface
    is. The fused points are the means, per output cell, of the frames' own points (at their
    refined poses) that lie on that surface (within the truncation), in cells that at least
    ``min_cell_points`` of them support: the measurements the frames agree on, at their own
    precision rather than the field's (a projective field is off by up to half a pixel's
    footprint at tilted surfaces). Each frame's points are kept in ``frame.measured``.
    """
    from tpvp.neighbours import Neighbours

    measurements = [_measurements(f, config, scale) for f in frames]
    for f, (points, _) in zip(frames, measurements):
        f.measured = points
    cell = config.output_voxel * scale
    surface, vertices, triangles = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    try:  # open3d raises on a grid without blocks or without a zero crossing
        if grid.hashmap().size() > 0:
            surface = grid.extract_point_cloud(weight_threshold=0.5).point.positions.numpy().astype(np.float64)
            mesh = grid.extract_triangle_mesh(weight_threshold=0.5)
            vertices = mesh.vertex.positions.numpy().astype(np.float64).reshape(-1, 3)
            if len(vertices):
                triangles = mesh.triangle.indices.numpy().astype(np.int64).reshape(-1, 3)
    except RuntimeError:
        pass
    surface = surface.reshape(-1, 3)
    if len(surface) == 0:  # a plant a few pixels wide leaves no surface in the field
        return _cell_means(np.vstack([m for m, _ in measurements]), cell, 1), vertices, triangles, True
    tree = Neighbours(surface)
    agreed = []
    for points, tolerance in measurements:
        if len(points):
            dist, _ = tree.query(points)
            agreed.append(points[dist.reshape(-1) <= tolerance])
    measured = np.vstack(agreed) if agreed else surface[:0]
    return _cell_means(measured, cell, config.min_cell_points), vertices, triangles, False


def _measurements(f: _Frame, config: FusionConfig, scale: float) -> tuple[np.ndarray, float]:
    """A frame's kept points in the world (a pixel grid no finer than a fifth of an output cell's
    width at the median depth) and how far from the fused surface they may lie: the truncation."""
    if f.median <= 0:
        return np.zeros((0, 3)), 0.0
    camera = f.frame.camera
    footprint = f.median / camera.fx
    stride = max(1, int(config.output_voxel * scale / (5.0 * footprint)))
    voxel = config.voxel_size * scale
    tolerance = max(config.truncation * voxel, config.truncation_sigmas * float(config.sigma(f.median, camera.fx)))
    return _kept_points(f, stride), tolerance


def _cell_means(points: np.ndarray, cell: float, min_points: int = 1) -> np.ndarray:
    """Mean of the points of each ``cell``-edge cell of the grid anchored at the world origin
    that holds at least ``min_points`` of them."""
    from tpvp.raycast import encode_keys

    if len(points) == 0:
        return points.reshape(0, 3)
    codes = encode_keys(np.floor(points / cell).astype(np.int64))
    _, inverse, counts = np.unique(codes, return_inverse=True, return_counts=True)
    sums = np.column_stack([np.bincount(inverse, weights=points[:, i], minlength=len(counts)) for i in range(3)])
    keep = counts >= min_points
    return sums[keep] / counts[keep, None]


def _thickness(frames: list[_Frame], fused: np.ndarray, config: FusionConfig, scale: float) -> float:
    """Residual thickness, metres: the root mean square distance of the frames' points (refined
    poses) to the fused surface along its normal (of the fused points' 8 nearest), over the
    points within two output cells of it (farther ones belong to no surface)."""
    from tpvp.neighbours import Neighbours

    if len(fused) < 3:
        return math.nan
    tree = Neighbours(fused)
    _, idx = tree.query(fused, k=min(8, len(fused)))
    near = fused[idx] - fused[idx].mean(axis=1, keepdims=True)
    normal = np.linalg.eigh(np.einsum("nki,nkj->nij", near, near))[1][:, :, 0]
    points = [f.measured for f in frames if f.measured is not None and len(f.measured)]
    if not points:
        return math.nan
    points = np.vstack(points)
    dist, nearest = tree.query(points)
    dist, nearest = dist.reshape(-1), nearest.reshape(-1)
    close = dist <= 2.0 * config.output_voxel * scale
    if not close.any():
        return math.nan
    along = np.einsum("ij,ij->i", points[close] - fused[nearest[close]], normal[nearest[close]])
    return float(np.sqrt(np.mean(along ** 2)))


def _resolve_scale(config: FusionConfig, cleaned: Sequence[_Frame], plant_scale: float | None) -> float:
    """The given plant scale, else ``config.plant_scale``; 'auto' measures it on the cleaned
    frames' samples at their reported poses, so flying pixels (removed with the depth jumps they
    sit on) do not inflate it."""
    if plant_scale is not None:
        value = check_plant_scale(plant_scale)
        if value == "auto":
            raise ValueError("plant_scale must be a number here; 'auto' goes in the config")
        return float(value)
    value = check_plant_scale(config.plant_scale)
    if value != "auto":
        return float(value)
    from tpvp.scale import plant_radius

    points = np.vstack([_transform(f.pose, f.sample) for f in cleaned] or [np.zeros((0, 3))])
    if len(points) < MIN_SCALE_POINTS:  # a seedling a few pixels wide keeps no patch: its kept pixels
        points = np.vstack([_kept_points(f) for f in cleaned])
    if len(points) == 0:
        raise ValueError("no frame keeps any depth after cleaning: nothing to measure the plant scale on")
    return plant_radius(points, "frames") / PAPER_PLANT_RADIUS


#: Fewest cleaned sample points the plant scale is measured on; below, every kept pixel counts.
MIN_SCALE_POINTS = 50


def _kept_points(frame: _Frame, stride: int = 1) -> np.ndarray:
    """World points of the pixels ``frame`` kept after cleaning (every ``stride``-th row and
    column), at its current pose."""
    depth = frame.depth[::stride, ::stride]
    keep = depth > 0
    rays = pixel_rays(frame.frame.camera)[frame.box][::stride, ::stride][keep].astype(np.float64)
    return _transform(frame.pose, rays * depth[keep][:, None].astype(np.float64))


def fuse_frames(frames: Sequence[DepthFrame], config: FusionConfig | None = None, *,
                plant_scale: float | None = None) -> FusedModel:
    """Fuse a cycle's depth frames into one surface (the module docstring's four steps).

    Args:
        frames: The cycle's frames in capture order (at least one), each with its reported pose.
        config: Settings (default :class:`FusionConfig`).
        plant_scale: The plant scale s of every length; default ``config.plant_scale``
            ('auto': measured on the frames).

    Returns:
        A :class:`FusedModel`.

    Raises:
        ValueError: No frames, a frame that is not a :class:`DepthFrame`, or frames whose
            cleaned depths leave no surface.
    """
    config = config or FusionConfig()
    frames = list(frames)
    if not frames:
        raise ValueError("fuse_frames needs at least one frame")
    for i, f in enumerate(frames):
        if not isinstance(f, DepthFrame):
            raise ValueError(f"frames[{i}] is a {type(f).__name__}, not a DepthFrame")
    t0 = time.perf_counter()
    cleaned = [_clean(i, f, config, max(config.icp_points, config.icp_fine_points)) for i, f in enumerate(frames)]
    scale = _resolve_scale(config, cleaned, plant_scale)
    t1 = time.perf_counter()
    quality = _refine(cleaned, config, scale) if config.refine_poses else {
        f.index: (math.nan, math.nan, False) for f in cleaned}
    t2 = time.perf_counter()
    grid = _integrate(cleaned, config, scale)
    t3 = time.perf_counter()
    points, vertices, triangles, no_field = _extract(grid, cleaned, config, scale)
    if len(points) == 0:
        raise ValueError("the frames leave no surface after cleaning (every depth is out of range or at an edge)")
    thickness = _thickness(cleaned, points, config, scale)
    t4 = time.perf_counter()
    fused = []
    for f in cleaned:
        fitness, rmse, refined = quality[f.index]
        t, r = pose_difference(f.reported, f.pose)
        pose = View(f.frame.pose.id, f.pose[:3, 3], matrix_to_quaternion(f.pose[:3, :3]))
        fused.append(FrameFusion(f.index, f.frame.view_id, pose, t * 1e3, r, fitness, rmse * 1e3, refined,
                                 f.kept))
    flags = ("pose_refinement_refused",) if config.refine_poses and any(
        not q[2] for i, q in quality.items() if i > 0) else ()
    if no_field:
        flags += ("no_tsdf_surface",)
    seconds = {"clean": t1 - t0, "refine": t2 - t1, "integrate": t3 - t2, "extract": t4 - t3, "total": t4 - t0}
    return FusedModel(points, vertices, triangles, tuple(fused), thickness, scale, seconds, flags)
