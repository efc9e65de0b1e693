"""Which voxels a camera sees: ray casting against voxel cubes with open3d's Embree scene.

Shared by the simulated scanner (ground truth at 0.002 m) and the planner's visibility model
(the approximation at 0.004 m), so both use the same camera model. A view *sees* a voxel when
the voxel's centre projects into the image within range and the first surface hit by the ray
from the camera centre to that voxel centre belongs to the voxel itself (REFERENCE 3: "the first
occupied voxel along the ray to it is that voxel"). Occluders (the table plane) block rays but
are never reported.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np
import scipy.sparse as sp

from tpvp.data.readers import validate_points
from tpvp.sim.camera import Camera
from tpvp.viewspace import View

# Unit cube corners and its 12 triangles (outward winding; Embree does not cull, so order is
# only for tidiness).
_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_CUBE_TRIANGLES = np.array([
    [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # x- , x+
    [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # y- , y+
    [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # z- , z+
], dtype=np.int64)


def cube_mesh(centers: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(8M, 3)`` float32 and triangles ``(12M, 3)`` uint32 of axis-aligned cubes."""
    m = len(centers)
    vertices = (centers[:, None, :] + size * _CORNERS[None, :, :]).reshape(-1, 3)
    triangles = (_CUBE_TRIANGLES[None, :, :] + 8 * np.arange(m)[:, None, None]).reshape(-1, 3)
    return vertices.astype(np.float32), triangles.astype(np.uint32)


class VoxelScene:
    """A ray-casting scene of occupied voxels (and optional occluding triangles).

    Parameters
    ----------
    centers:
        ``(M, 3)`` voxel centres, metres, world frame.
    voxel_size:
        Edge length of the voxel cubes, metres.
    occluders:
        Optional ``(T, 3, 3)`` triangles (metres) that block rays but are never seen.
    """

    def __init__(self, centers: np.ndarray, voxel_size: float, *, occluders: np.ndarray | None = None):
        import open3d as o3d  # heavy import (about 0.7 s): only when a scene is built

        self.centers = validate_points(centers, "voxel centres")
        if not voxel_size > 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        self.voxel_size = float(voxel_size)
        vertices, triangles = cube_mesh(self.centers, self.voxel_size)
        if occluders is not None:
            occ = np.asarray(occluders, dtype=np.float64)
            if occ.ndim != 3 or occ.shape[1:] != (3, 3):
                raise ValueError(f"occluders must have shape (T, 3, 3), got {occ.shape}")
            base = len(vertices)
            vertices = np.vstack([vertices, occ.reshape(-1, 3).astype(np.float32)])
            triangles = np.vstack([triangles, (base + np.arange(3 * len(occ))).reshape(-1, 3).astype(np.uint32)])
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
        self._o3d = o3d

    def __len__(self) -> int:
        return len(self.centers)

    def first_hits(self, origin: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cast rays from ``origin`` (3,) toward ``targets`` (K, 3).

        Returns ``(voxel, distance)``: the index of the first voxel hit (-1 for an occluder or
        nothing) and the hit distance in metres (inf for nothing).
        """
        directions = targets - origin
        lengths = np.linalg.norm(directions, axis=1, keepdims=True)
        directions = directions / np.maximum(lengths, 1e-12)
        rays = np.hstack([np.broadcast_to(origin, directions.shape), directions]).astype(np.float32)
        result = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        prim = result["primitive_ids"].numpy().astype(np.int64)
        t_hit = result["t_hit"].numpy().astype(np.float64)
        voxel = np.where(prim < 12 * len(self.centers), prim // 12, -1)
        voxel[~np.isfinite(t_hit)] = -1
        return voxel, t_hit

    def visible(self, view: View, camera: Camera | None = None, *, among: np.ndarray | None = None) -> np.ndarray:
        """Sorted ``int64`` indices of the voxels ``view`` sees.

        ``among``: sorted voxel indices to test (e.g. the surface voxels); default all. Voxels
        outside it still occlude.
        """
        camera = camera or Camera()
        if among is None:
            candidates = np.flatnonzero(camera.in_frustum(self.centers, view))
        else:
            among = np.asarray(among, dtype=np.int64)
            candidates = among[camera.in_frustum(self.centers[among], view)]
        if candidates.size == 0:
            return candidates.astype(np.int64)
        hit, _ = self.first_hits(view.position, self.centers[candidates])
        return candidates[hit == candidates]

    def visibility_matrix(self, views: Iterable[View], camera: Camera | None = None) -> sp.csr_matrix:
        """Boolean ``(V, M)`` CSR matrix: entry (v, i) is set when view v sees voxel i."""
        camera = camera or Camera()
        return rows_to_matrix([self.visible(view, camera) for view in views], len(self.centers))


def rows_to_matrix(rows: list[np.ndarray], n_columns: int) -> sp.csr_matrix:
    """Boolean ``(len(rows), n_columns)`` CSR matrix whose row k is set at the indices ``rows[k]``."""
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    indices = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    return sp.csr_matrix((np.ones(len(indices), dtype=bool), indices, indptr), shape=(len(rows), n_columns))


def table_plane(z: float, center_xy, size: float) -> np.ndarray:
    """Two triangles (2, 3, 3) of a ``size`` square at height ``z`` centred at ``center_xy``."""
    cx, cy = float(center_xy[0]), float(center_xy[1])
    h = 0.5 * float(size)
    a, b, c, d = ([cx - h, cy - h, z], [cx + h, cy - h, z], [cx + h, cy + h, z], [cx - h, cy + h, z])
    return np.array([[a, b, c], [a, c, d]], dtype=np.float64)


def table_under(centers: np.ndarray, voxel_size: float, size: float, *, z: float | None = None) -> np.ndarray:
    """The hemisphere setting's table: a ``size`` square just under the voxels, centred below them."""
    if z is None:
        z = float(centers[:, 2].min()) - 0.5 * voxel_size - 1e-4
    return table_plane(z, centers[:, :2].mean(axis=0), size)


def voxelize(points: np.ndarray, voxel_size: float, *, origin=None) -> np.ndarray:
    """Centres ``(M, 3)`` of the occupied voxels of a ``voxel_size`` grid anchored at ``origin``.

    The grid is anchored at the world origin unless ``origin`` is given, so two clouds voxelised
    at one size share a grid. Centres are returned in lexicographic order of their grid keys.
    """
    keys = voxel_keys(points, voxel_size, origin=origin)
    unique = np.unique(keys, axis=0)
    base = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return base + (unique + 0.5) * voxel_size


def voxel_keys(points: np.ndarray, voxel_size: float, *, origin=None) -> np.ndarray:
    """Integer grid keys ``(N, 3)`` of ``points`` on a ``voxel_size`` grid anchored at ``origin``."""
    pts = validate_points(points)
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    base = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return np.floor((pts - base) / voxel_size).astype(np.int64)
