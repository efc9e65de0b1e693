"""Visibility model of the planner: which surface voxels of the approximation each view sees.

Paper Sec. III-B: the inflated approximation P~+ is voxelised at 0.004 m; its *surface* voxels
(occupied voxels with at least one empty 6-neighbour) are the set covering's elements, and every
candidate view is ray-cast against the occupied voxels to find the surface voxels it sees. The
camera model and the visibility rule are those of the simulated scanner (:mod:`tpvp.raycast`):
a voxel is seen when its centre projects into the image within range and the first cube hit by
the ray to that centre is the voxel's own. In the hemisphere setting the table plane under the
plant occludes as it does in the simulator.

Grid shifts (``grid_shifts``): which views see a voxel of the approximation depends on where
the grid's cell walls fall (a ray at a grazing angle clears a neighbour cube on one grid and not
on another), and the last views of a cover are bought for voxels one to three views see. With
``grid_shifts = K > 1`` the approximation is voxelised on K grids, the first anchored at the world
origin and the others shifted by half a voxel along two axes (K = 2: along all three), each grid
is ray-cast on its own, and the set cover's elements are the surface voxels of all K grids
together: a target coverage is then the mean of the grids' coverages, so a plan is not bought
for one grid's chance detail.

Everything is vectorised: voxel keys are hashed into int64 codes and neighbours are found by a
sorted search; each view's frustum is culled, then the rays of many views are cast in one
open3d call (no Python loop over voxels).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sp
from pydantic import BaseModel, ConfigDict, Field

from tpvp.bounds import MAX_COUNT, MAX_MAGNITUDE, MIN_GRID_M
from tpvp.data.readers import validate_points
from tpvp.neighbours import Neighbours
from tpvp.raycast import (VoxelScene, decode_keys, encode_keys, grid_anchor, occupied_faces, rows_to_matrix,
                          table_height, table_plane, table_under, voxel_keys)
from tpvp.sim.camera import Camera
from tpvp.viewspace import View

__all__ = [
    "GRID_SHIFTS",
    "SurfaceVisibility",
    "VisibilityConfig",
    "compute_visibility",
    "surface_voxels",
    "table_plane",
]

#: Anchors of the K voxel grids of ``grid_shifts = K``, in voxels (the first always the world origin).
GRID_SHIFTS = {
    1: ((0.0, 0.0, 0.0),),
    2: ((0.0, 0.0, 0.0), (0.5, 0.5, 0.5)),
    3: ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.0, 0.5)),
    4: ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.0, 0.5), (0.0, 0.5, 0.5)),
}


class VisibilityConfig(BaseModel):
    """Options of the visibility stage (paper Sec. III-B)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    voxel_size: float = Field(
        0.002, ge=MIN_GRID_M, le=MAX_MAGNITUDE, description="Voxel edge of the approximation's surface voxels, metres "
        "(the paper: OctoMap at 0.004 m, preset `paper`)."
    )
    table: bool = Field(
        False, description="Add an occluding table plane under the plant (the hemisphere "
        "setting of the simulator, docs/method.md#the-simulator-behind-the-published-numbers)."
    )
    table_size: float = Field(0.4, gt=0, le=MAX_MAGNITUDE, description="Edge of the square table plane, metres.")
    table_z: float | None = Field(
        None, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, description="Height of the table plane, metres; None: just "
        "under the lowest approximation voxel."
    )
    min_view_clearance: float = Field(
        0.01, ge=0, le=MAX_MAGNITUDE, description="A view closer than this to an occupied voxel is 'inside the "
        "plant' and rejected, metres."
    )
    grid_shifts: int = Field(
        1, ge=1, le=len(GRID_SHIFTS), description="Voxel grids the approximation is voxelised "
        "on (the first at the world origin, the others shifted by half a voxel); the set cover's "
        "elements are the surface voxels of all of them (the module docstring). 1: one grid, "
        "the paper's model."
    )
    grid_shifts_max_views: int = Field(
        256, ge=1, le=MAX_COUNT, description="Above this many candidate views only the first grid is used: "
        "each extra grid costs one more ray casting of every view and a larger set cover, "
        "which a large reachable space cannot afford in its time budget."
    )


@dataclass(frozen=True, eq=False)
class SurfaceVisibility:
    """The set covering's input built from an approximation.

    Attributes:
        centers: (S, 3) float64 surface voxel centres, metres (with grid shifts: every grid's,
            grid after grid).
        matrix: (V, S) boolean CSR matrix, ``matrix[v, s]`` when view ``v`` sees voxel ``s``.
        voxel_size: Voxel edge, metres.
        n_occupied: Number of occupied voxels (surface and interior) used as occluders (of the
            first grid).
        seconds: Wall-clock time of the voxelisation and ray casting.
        grid: (S,) int grid of every voxel (``0`` .. ``grid_shifts - 1``); None: one grid.
    """

    centers: np.ndarray
    matrix: sp.csr_matrix
    voxel_size: float
    n_occupied: int
    seconds: float
    grid: np.ndarray | None = None

    @property
    def seeable(self) -> np.ndarray:
        """(S,) boolean: the voxel is seen by at least one view."""
        return np.asarray(self.matrix.sum(axis=0)).ravel() > 0


def surface_voxels(points: np.ndarray, voxel_size: float, *, origin=None) -> tuple[np.ndarray, np.ndarray]:
    """Voxelise ``points`` and flag the surface voxels.

    Args:
        points: (N, 3) points, metres.
        voxel_size: Grid edge, metres; the grid is anchored at the world origin (as
            :func:`tpvp.raycast.voxelize`), so clouds voxelised at one size share a grid.
        origin: (3,) anchor of the grid instead of the world origin, metres.

    Returns:
        ``(centers (M, 3) float64, surface (M,) bool)``: occupied voxel centres in lexicographic
        key order, and whether each has at least one empty 6-neighbour.
    """
    pts = validate_points(points, "points")
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size!r}")
    codes = np.unique(encode_keys(voxel_keys(pts, voxel_size, origin=origin)))  # ascending
    keys = decode_keys(codes)  # lexicographic order, since the code preserves it
    surface = ~occupied_faces(keys).all(axis=1)
    return grid_anchor(origin) + (keys + 0.5) * voxel_size, surface


def compute_visibility(
    points: np.ndarray,
    views: Sequence[View],
    *,
    voxel_size: float = 0.004,
    camera: Camera | None = None,
    table: bool = False,
    table_size: float = 0.4,
    table_z: float | None = None,
    min_view_clearance: float = 0.01,
    grid_shifts: int = 1,
) -> SurfaceVisibility:
    """Surface voxels of ``points`` and the (V, S) matrix of which views see them.

    Args:
        points: (N, 3) approximation of the plant (P~+), metres.
        views: Candidate views (a :class:`~tpvp.viewspace.ViewSpace` or any sequence of views).
        voxel_size: Voxel edge, metres.
        camera: Camera model; default the simulator's (docs/method.md#the-simulator-behind-the-published-numbers).
        table: Add the occluding table plane under the plant.
        table_size: Table edge, metres.
        table_z: Table height, metres; None puts it just under the lowest voxel.
        min_view_clearance: Reject a view closer than this to an occupied voxel, metres.
        grid_shifts: Voxel grids (1 to 4, :data:`GRID_SHIFTS`); their surface voxels are the
            matrix's columns, grid after grid (the module docstring).

    Returns:
        A :class:`SurfaceVisibility`.

    Raises:
        ValueError: On bad points, no views, or a view inside the plant.
    """
    t0 = time.perf_counter()
    views = list(views)
    if not views:
        raise ValueError("views must hold at least one view")
    if int(grid_shifts) not in GRID_SHIFTS:
        raise ValueError(f"grid_shifts must be one of {sorted(GRID_SHIFTS)}, got {grid_shifts!r}")
    camera = camera or Camera()
    origins = [np.asarray(o) * voxel_size for o in GRID_SHIFTS[int(grid_shifts)]]
    grids = [surface_voxels(points, voxel_size, origin=o) for o in origins]
    _check_clearance(grids[0][0], views, min_view_clearance + 0.5 * np.sqrt(3) * voxel_size)
    if table and table_z is None:  # one table for every grid: under the lowest voxel of any
        table_z = min(table_height(c, voxel_size) for c, _ in grids)
    centers, matrices = [], []
    for origin, (occupied, surface) in zip(origins, grids):
        occluders = None
        if table:
            occluders = table_under(occupied, voxel_size, table_size, z=float(table_z))
        scene = VoxelScene(occupied, voxel_size, occluders=occluders, origin=origin)
        surf_idx = np.flatnonzero(surface)
        # Rays of many views cast together; columns are positions in surf_idx (sorted: searchsorted).
        rows = [np.searchsorted(surf_idx, r) for r in scene.visible_rows(views, camera, among=surf_idx)]
        centers.append(occupied[surf_idx])
        matrices.append(rows_to_matrix(rows, len(surf_idx)))
    grid = None
    if len(grids) > 1:
        grid = np.repeat(np.arange(len(grids)), [len(c) for c in centers])
    matrix = matrices[0] if len(matrices) == 1 else sp.hstack(matrices, format="csr")
    return SurfaceVisibility(np.vstack(centers), matrix, float(voxel_size), len(grids[0][0]),
                             time.perf_counter() - t0, grid)


def _check_clearance(centers: np.ndarray, views: Sequence[View], clearance: float) -> None:
    positions = np.array([v.position for v in views])
    dist, _ = Neighbours(centers).query(positions)
    inside = [views[i].id for i in np.flatnonzero(dist < clearance)]
    if inside:
        raise ValueError(f"views {inside} lie inside the plant (closer than {clearance:.4f} m)")
