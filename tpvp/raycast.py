"""Which voxels a camera sees: ray casting against voxel cubes with open3d's Embree scene.

Shared by the simulated scanner (ground truth at 0.002 m) and the planner's visibility model
(the approximation at 0.004 m), so both use the same camera model. A view *sees* a voxel when
the voxel's centre projects into the image within range and the first surface hit by the ray
from the camera centre to that voxel centre belongs to the voxel itself (docs/method.md#the-simulator-behind-the-published-numbers: "the first
occupied voxel along the ray to it is that voxel"). Occluders (the table plane) block rays but
are never reported.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Iterable

import numpy as np
import scipy.sparse as sp

from tpvp.data.readers import validate_points
from tpvp.sim.camera import Camera
from tpvp.viewspace import View

#: Offsets to the 6 face neighbours of a voxel, in the column order of :func:`occupied_faces`.
FACE_OFFSETS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64
)
_KEY_BITS = 21  # per axis: +-1e6 voxels, far beyond any plant

#: A ray is culled by its entry face only when the entry axis leads the others by this factor,
#: so the ray runs at least about 1 % of a voxel edge inside the blocking neighbour (float32
#: ray casting resolves that by orders of magnitude).
_ENTRY_MARGIN = 1.01

#: Rays cast per open3d call by :meth:`VoxelScene.visible_rows` (about 100 MB of rays and hits).
_MAX_RAYS = 1 << 21

#: :meth:`VoxelScene.visible_rows` splits its views over threads only with at least this many
#: views per thread, and over at most :data:`_MAX_WORKERS` threads. Below it the threads do not
#: pay: the paper's 63-view sphere took 0.080 s per plant in 3 threads against 0.065 s in one,
#: its 32-view hemisphere 0.060 s either way (2 cores).
_MIN_VIEWS_PER_WORKER = 128
_MAX_WORKERS = 4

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


def encode_keys(keys: np.ndarray) -> np.ndarray:
    """Injective, order-preserving int64 code of ``(K, 3)`` integer grid keys (|k| < 2**20)."""
    off = keys + (1 << (_KEY_BITS - 1))
    if np.any(off < 0) or np.any(off >= (1 << _KEY_BITS)):
        raise ValueError("points span more than 2**20 voxels per axis; use a larger voxel_size")
    return (off[:, 0] << (2 * _KEY_BITS)) | (off[:, 1] << _KEY_BITS) | off[:, 2]


def decode_keys(codes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_keys`: (K,) int64 codes -> (K, 3) integer keys."""
    mask = (1 << _KEY_BITS) - 1
    off = np.column_stack([codes >> (2 * _KEY_BITS), (codes >> _KEY_BITS) & mask, codes & mask])
    return off - (1 << (_KEY_BITS - 1))


def occupied_faces(keys: np.ndarray) -> np.ndarray:
    """``(K, 6)`` bool: the neighbour of each voxel across each face (:data:`FACE_OFFSETS`) is
    among ``keys`` (K, 3) int64; a sorted search over the keys' codes, no Python loop."""
    codes = encode_keys(keys)
    order = np.argsort(codes, kind="stable")
    sorted_codes = codes[order]
    neighbour_codes = encode_keys((keys[:, None, :] + FACE_OFFSETS[None, :, :]).reshape(-1, 3))
    pos = np.minimum(np.searchsorted(sorted_codes, neighbour_codes), len(codes) - 1)
    return (sorted_codes[pos] == neighbour_codes).reshape(-1, 6)


def _grid_keys(centers: np.ndarray, voxel_size: float, origin: np.ndarray) -> np.ndarray | None:
    """Keys of ``centers`` on the ``voxel_size`` grid anchored at ``origin``, None when off it."""
    keys = np.rint((centers - origin) / voxel_size - 0.5).astype(np.int64)
    if not np.allclose(origin + (keys + 0.5) * voxel_size, centers, rtol=0.0, atol=1e-3 * voxel_size):
        return None
    return keys if len(np.unique(encode_keys(keys))) == len(keys) else None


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
    origin:
        ``(3,)`` anchor of the grid the centres lie on (default the world origin, as
        :func:`voxelize` anchors it); only the exact entry-face cull uses it.
    """

    def __init__(self, centers: np.ndarray, voxel_size: float, *, occluders: np.ndarray | None = None,
                 origin=None):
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
        keys = _grid_keys(self.centers, self.voxel_size, grid_anchor(origin)) if len(self.centers) else None
        # Occupied face neighbours of each voxel, for the exact entry-face cull of visible_rows.
        self._blocked = None if keys is None else occupied_faces(keys)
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
        return self._cast(np.broadcast_to(origin, np.shape(targets)), targets)

    def _cast(self, origins: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits of rays from ``origins`` (K, 3) toward ``targets`` (K, 3), one open3d call."""
        directions = targets - origins
        lengths = np.linalg.norm(directions, axis=1, keepdims=True)
        directions = directions / np.maximum(lengths, 1e-12)
        rays = np.hstack([origins, directions]).astype(np.float32)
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
        return self.visible_rows([view], camera, among=among)[0]

    def visible_rows(self, views: Iterable[View], camera: Camera | None = None, *,
                     among: np.ndarray | None = None, max_rays: int = _MAX_RAYS,
                     workers: int | None = None) -> list[np.ndarray]:
        """:meth:`visible` of every view, its rays cast together in calls of up to ``max_rays``.

        The views are split into up to ``workers`` contiguous parts (default: the CPU count, at
        most 4, and at least 128 views a part) handled in parallel threads: the culls' numpy
        arithmetic and open3d's ray casting release the GIL (1000 views of a 5-plant row on 2
        cores, alternating runs: 1.93-2.17 s against 2.46-2.89 s in one thread). The rows are
        the same in any split.

        Two culls run before any ray is cast, both exact:

        * the entry face (first, the cheaper test): a ray aimed at a voxel's centre enters its
          cube through the face across the axis of the largest centre offset. When the
          neighbour across that face is occupied, the ray runs through the neighbour first, so
          the voxel is not seen and its ray need not be cast. The cull applies only when the
          entry axis leads the others by ``_ENTRY_MARGIN`` and the camera is outside the
          neighbour cell, so the ray's path through the neighbour is long against float32
          precision; and only when the centres lie on the grid of ``voxel_size`` anchored at
          the scene's ``origin`` (as :func:`voxelize` makes them);
        * the frustum: only voxels that project into the image within range are candidates.

        The remaining rays of many views are cast together in one open3d call per block of up
        to ``max_rays`` rays (per-call overhead dominates views of a few thousand rays).
        """
        views = list(views)
        if workers is None:
            workers = min(_MAX_WORKERS, os.cpu_count() or 1)
        parts = max(1, min(int(workers), len(views) // _MIN_VIEWS_PER_WORKER))
        if parts == 1:
            return self._rows(views, camera, among, max_rays)
        bounds = np.linspace(0, len(views), parts + 1).astype(int)
        with ThreadPoolExecutor(max_workers=parts) as pool:
            chunks = pool.map(lambda ab: self._rows(views[ab[0]:ab[1]], camera, among, max_rays),
                              zip(bounds[:-1], bounds[1:]))
            return [row for chunk in chunks for row in chunk]

    def _rows(self, views: list[View], camera: Camera | None, among: np.ndarray | None,
              max_rays: int) -> list[np.ndarray]:
        """:meth:`visible_rows` of ``views`` in the calling thread."""
        camera = camera or Camera()
        among = np.arange(len(self.centers)) if among is None else np.asarray(among, dtype=np.int64)
        targets = self.centers[among]
        rows: list[np.ndarray] = []
        block: list[tuple[View, np.ndarray]] = []
        pending = 0
        blocked = None if self._blocked is None else self._blocked[among]
        columns = np.ascontiguousarray(targets.T)
        for view in views:
            if blocked is None:
                candidates = among[camera.in_frustum(targets, view)]
            else:  # the entry-face cull is the cheaper one, so the frustum tests what it leaves
                open_ = np.flatnonzero(~self._entry_blocked(columns, blocked, view.position))
                candidates = among[open_[camera.in_frustum(targets[open_], view)]]
            block.append((view, candidates))
            pending += candidates.size
            if pending >= max_rays:
                rows += self._visible_block(block)
                block, pending = [], 0
        return rows + self._visible_block(block)

    def _entry_blocked(self, columns: np.ndarray, blocked: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """(K,) bool: the ray from ``origin`` to each target centre (``columns`` (3, K), the
        targets' x, y, z rows) passes an occupied face neighbour (``blocked`` (K, 6)) before it
        reaches the target's own cube. Column arithmetic: no reductions over short rows."""
        dx, dy, dz = columns[0] - origin[0], columns[1] - origin[1], columns[2] - origin[2]
        ax, ay, az = np.abs(dx), np.abs(dy), np.abs(dz)
        x_leads = (ax >= ay) & (ax >= az)  # ties go to the first axis, as argmax would
        y_leads = ~x_leads & (ay >= az)
        lead = np.maximum(np.maximum(ax, ay), az)
        second = np.maximum(np.minimum(ax, ay), np.minimum(np.maximum(ax, ay), az))
        # The ray enters across the face opposite the offset's sign: a positive offset along
        # the leading axis a meets the neighbour at -1 (FACE_OFFSETS row 2a + 1), else +1 (2a).
        positive = np.where(x_leads, dx > 0, np.where(y_leads, dy > 0, dz > 0))
        face = np.where(x_leads, 0, np.where(y_leads, 2, 4)) + positive
        clear = (lead > _ENTRY_MARGIN * second) & (lead > 1.5 * self.voxel_size)
        return blocked[np.arange(len(face)), face] & clear

    def _visible_block(self, block: list[tuple[View, np.ndarray]]) -> list[np.ndarray]:
        """Seen voxels of each ``(view, candidate indices)`` pair, cast in one call."""
        if not block:
            return []
        candidates = np.concatenate([c for _, c in block]).astype(np.int64)
        counts = [c.size for _, c in block]
        if candidates.size == 0:
            return [np.zeros(0, dtype=np.int64) for _ in block]
        origins = np.repeat(np.array([v.position for v, _ in block]), counts, axis=0)
        hit, _ = self._cast(origins, self.centers[candidates])
        seen = hit == candidates
        splits = np.cumsum(counts)[:-1]
        return [c[s] for c, s in zip(np.split(candidates, splits), np.split(seen, splits))]

    def visibility_matrix(self, views: Iterable[View], camera: Camera | None = None) -> sp.csr_matrix:
        """Boolean ``(V, M)`` CSR matrix: entry (v, i) is set when view v sees voxel i."""
        return rows_to_matrix(self.visible_rows(views, camera), len(self.centers))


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


def table_height(centers: np.ndarray, voxel_size: float) -> float:
    """Height of a table just under the lowest of the voxels ``centers`` (K, 3)."""
    return float(centers[:, 2].min()) - 0.5 * voxel_size - 1e-4


def table_under(centers: np.ndarray, voxel_size: float, size: float, *, z: float | None = None) -> np.ndarray:
    """The hemisphere setting's table: a ``size`` square just under the voxels, centred below them."""
    if z is None:
        z = table_height(centers, voxel_size)
    return table_plane(z, centers[:, :2].mean(axis=0), size)


def grid_anchor(origin=None) -> np.ndarray:
    """The (3,) float64 anchor of a voxel grid: ``origin``, or the world origin when None."""
    return np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64).reshape(3)


def voxelize(points: np.ndarray, voxel_size: float, *, origin=None) -> np.ndarray:
    """Centres ``(M, 3)`` of the occupied voxels of a ``voxel_size`` grid anchored at ``origin``.

    The grid is anchored at the world origin unless ``origin`` is given, so two clouds voxelised
    at one size share a grid. Centres are returned in lexicographic order of their grid keys.
    """
    keys = voxel_keys(points, voxel_size, origin=origin)
    unique = np.unique(keys, axis=0)
    return grid_anchor(origin) + (unique + 0.5) * voxel_size


def voxel_keys(points: np.ndarray, voxel_size: float, *, origin=None) -> np.ndarray:
    """Integer grid keys ``(N, 3)`` of ``points`` on a ``voxel_size`` grid anchored at ``origin``."""
    pts = validate_points(points)
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    return np.floor((pts - grid_anchor(origin)) / voxel_size).astype(np.int64)
