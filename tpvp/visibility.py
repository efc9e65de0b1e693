"""Visibility model of the planner: which surface voxels of the approximation each view sees.

Paper Sec. III-B: the inflated approximation P~+ is voxelised at 0.004 m; its *surface* voxels
(occupied voxels with at least one empty 6-neighbour) are the set covering's elements, and every
candidate view is ray-cast against the occupied voxels to find the surface voxels it sees. The
camera model and the visibility rule are those of the simulated scanner (:mod:`tpvp.raycast`):
a voxel is seen when its centre projects into the image within range and the first cube hit by
the ray to that centre is the voxel's own. In the hemisphere setting the table plane under the
plant occludes as it does in the simulator.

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

from tpvp.data.readers import validate_points
from tpvp.neighbours import Neighbours
from tpvp.raycast import VoxelScene, decode_keys, encode_keys, occupied_faces, rows_to_matrix, table_plane, table_under
from tpvp.sim.camera import Camera
from tpvp.viewspace import View

__all__ = [
    "SurfaceVisibility",
    "VisibilityConfig",
    "compute_visibility",
    "surface_voxels",
    "table_plane",
]

class VisibilityConfig(BaseModel):
    """Options of the visibility stage (paper Sec. III-B)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    voxel_size: float = Field(
        0.004, gt=0, description="Voxel edge of the approximation's surface voxels, metres "
        "(paper: OctoMap at 0.004 m)."
    )
    table: bool = Field(
        False, description="Add an occluding table plane under the plant (the hemisphere "
        "setting of the simulator, docs/method.md#the-simulator-behind-the-published-numbers)."
    )
    table_size: float = Field(0.4, gt=0, description="Edge of the square table plane, metres.")
    table_z: float | None = Field(
        None, description="Height of the table plane, metres; None: just under the lowest "
        "approximation voxel."
    )
    min_view_clearance: float = Field(
        0.01, ge=0, description="A view closer than this to an occupied voxel is 'inside the "
        "plant' and rejected, metres."
    )


@dataclass(frozen=True, eq=False)
class SurfaceVisibility:
    """The set covering's input built from an approximation.

    Attributes:
        centers: (S, 3) float64 surface voxel centres, metres.
        matrix: (V, S) boolean CSR matrix, ``matrix[v, s]`` when view ``v`` sees voxel ``s``.
        voxel_size: Voxel edge, metres.
        n_occupied: Number of occupied voxels (surface and interior) used as occluders.
        seconds: Wall-clock time of the voxelisation and ray casting.
    """

    centers: np.ndarray
    matrix: sp.csr_matrix
    voxel_size: float
    n_occupied: int
    seconds: float

    @property
    def seeable(self) -> np.ndarray:
        """(S,) boolean: the voxel is seen by at least one view."""
        return np.asarray(self.matrix.sum(axis=0)).ravel() > 0


def surface_voxels(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxelise ``points`` and flag the surface voxels.

    Args:
        points: (N, 3) points, metres.
        voxel_size: Grid edge, metres; the grid is anchored at the world origin (as
            :func:`tpvp.raycast.voxelize`), so clouds voxelised at one size share a grid.

    Returns:
        ``(centers (M, 3) float64, surface (M,) bool)``: occupied voxel centres in lexicographic
        key order, and whether each has at least one empty 6-neighbour.
    """
    pts = validate_points(points, "points")
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size!r}")
    codes = np.unique(encode_keys(np.floor(pts / voxel_size).astype(np.int64)))  # ascending
    keys = decode_keys(codes)  # lexicographic order, since the code preserves it
    surface = ~occupied_faces(keys).all(axis=1)
    return (keys + 0.5) * voxel_size, surface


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

    Returns:
        A :class:`SurfaceVisibility`.

    Raises:
        ValueError: On bad points, no views, or a view inside the plant.
    """
    t0 = time.perf_counter()
    views = list(views)
    if not views:
        raise ValueError("views must hold at least one view")
    camera = camera or Camera()
    centers, surface = surface_voxels(points, voxel_size)
    _check_clearance(centers, views, min_view_clearance + 0.5 * np.sqrt(3) * voxel_size)
    occluders = None
    if table:
        occluders = table_under(centers, voxel_size, table_size,
                                z=None if table_z is None else float(table_z))
    scene = VoxelScene(centers, voxel_size, occluders=occluders)
    surf_idx = np.flatnonzero(surface)
    # Rays of many views cast together; columns are positions in surf_idx (sorted: searchsorted).
    rows = [np.searchsorted(surf_idx, r) for r in scene.visible_rows(views, camera, among=surf_idx)]
    matrix = rows_to_matrix(rows, len(surf_idx))
    return SurfaceVisibility(centers[surf_idx], matrix, float(voxel_size), len(centers),
                             time.perf_counter() - t0)


def _check_clearance(centers: np.ndarray, views: Sequence[View], clearance: float) -> None:
    positions = np.array([v.position for v in views])
    dist, _ = Neighbours(centers).query(positions)
    inside = [views[i].id for i in np.flatnonzero(dist < clearance)]
    if inside:
        raise ValueError(f"views {inside} lie inside the plant (closer than {clearance:.4f} m)")
