"""The paper's metrics: surface coverage, movement cost and the Chamfer distance.

- Surface coverage (docs/method.md#the-simulator-behind-the-published-numbers): ``|unique ground-truth voxels observed| / |ground-truth voxels
  visible from the union of all views of the view space|`` (table voxels are never ground truth).
- Movement cost of an ordered view sequence: the sum of its legs, each either the straight
  segment (``"euclidean"``) or, for ``"sphere"`` (the simulator's metric), the shortest path that
  avoids the ball of radius ``r`` around the object: the straight segment when it misses the
  ball, else tangent + great-circle arc + tangent. The simulator uses ``r = object size *
  sqrt(2)``; with the paper's normalised object size 0.12 m that is about 0.170 m.
- Chamfer distance: the symmetric mean nearest-neighbour distance,
  ``(mean_a min_b |a-b| + mean_b min_a |a-b|) / 2`` in metres (the paper's Table IV reports it
  in millimetres).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from tpvp.data.readers import validate_points
from tpvp.neighbours import symmetric_chamfer

#: Radius of the ball a "sphere" move avoids for the paper's 0.12 m object, metres.
PAPER_DETOUR_RADIUS = 0.12 * math.sqrt(2.0)

METRICS = ("euclidean", "sphere")


def surface_coverage(observed_voxel_ids, visibility: sp.spmatrix) -> float:
    """Fraction in [0, 1] of the space-visible ground-truth voxels that were observed.

    ``visibility`` is the ``(V, M)`` boolean matrix of the whole view space (rows: views,
    columns: ground-truth voxels); ``observed_voxel_ids`` are column indices (duplicates ok).
    """
    visible = _space_visible(sp.csr_matrix(visibility))
    total = int(visible.sum())
    ids = np.unique(np.asarray(observed_voxel_ids, dtype=np.int64).ravel())
    if ids.size and (ids.min() < 0 or ids.max() >= visible.size):
        raise ValueError(f"observed voxel ids must lie in [0, {visible.size}), got {ids.min()}..{ids.max()}")
    return float(visible[ids].sum()) / total


def views_coverage(view_indices, visibility: sp.spmatrix) -> float:
    """Coverage of the union of the given rows (view indices) of ``visibility``."""
    matrix = sp.csr_matrix(visibility)
    rows = np.asarray(list(view_indices), dtype=np.int64)
    seen = matrix[rows].indices if rows.size else np.zeros(0, dtype=np.int64)
    return surface_coverage(seen, matrix)


def expected_coverage(visibility: sp.spmatrix, dropout: float, view_indices=None) -> float:
    """Expected coverage of capturing the given rows (default: every view of the space) once
    each, when a scanner loses every voxel a view sees independently with probability
    ``dropout``: the mean over the space-visible voxels of ``1 - dropout ** k``, ``k`` the
    captured views that see the voxel. With every view it is the ceiling no plan of distinct
    views captured once can exceed in expectation; with ``dropout == 0`` it is
    :func:`views_coverage`.
    """
    if not 0.0 <= float(dropout) < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {dropout!r}")
    matrix = sp.csr_matrix(visibility, dtype=bool)
    visible = _space_visible(matrix)
    if view_indices is not None:
        rows = np.asarray(list(view_indices), dtype=np.int64)
        matrix = matrix[rows] if rows.size else sp.csr_matrix(matrix.shape, dtype=bool)
    seen = np.bincount(matrix.indices, minlength=matrix.shape[1])[visible]
    return float(np.mean(1.0 - float(dropout) ** seen))


def _space_visible(matrix: sp.csr_matrix) -> np.ndarray:
    """(M,) the ground-truth voxels some view of the space sees; ValueError when none is."""
    visible = np.asarray(matrix.sum(axis=0)).ravel() > 0
    if not visible.any():
        raise ValueError("no ground-truth voxel is visible from the view space; coverage is undefined")
    return visible


def segment_cost(a, b, *, metric: str = "sphere", center=(0.0, 0.0, 0.0),
                 radius: float = PAPER_DETOUR_RADIUS) -> float:
    """Length of the move from ``a`` to ``b`` (3,) metres under ``metric``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    straight = float(np.linalg.norm(b - a))
    if metric == "euclidean":
        return straight
    if metric != "sphere":
        raise ValueError(f"unknown movement metric {metric!r}; use one of {METRICS}")
    if not radius > 0:
        raise ValueError(f"detour radius must be positive, got {radius}")
    c = np.asarray(center, dtype=np.float64)
    pa, pb = a - c, b - c
    da, db = float(np.linalg.norm(pa)), float(np.linalg.norm(pb))
    if da <= radius or db <= radius:
        raise ValueError(f"a view lies inside the detour ball (radius {radius:.4f} m) around the object")
    if straight == 0.0 or not _segment_hits_ball(pa, pb, radius):
        return straight
    angle = math.acos(max(-1.0, min(1.0, float(pa @ pb) / (da * db))))
    ta, tb = math.acos(radius / da), math.acos(radius / db)
    arc = max(0.0, angle - ta - tb)
    return math.sqrt(da * da - radius * radius) + math.sqrt(db * db - radius * radius) + radius * arc


def _segment_hits_ball(pa: np.ndarray, pb: np.ndarray, radius: float) -> bool:
    d = pb - pa
    t = float(np.clip(-(pa @ d) / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(pa + t * d)) < radius


def cost_matrix(positions, *, metric: str = "sphere", center=(0.0, 0.0, 0.0),
                radius: float = PAPER_DETOUR_RADIUS) -> np.ndarray:
    """Symmetric ``(K, K)`` matrix of :func:`segment_cost` between ``positions`` (K, 3)."""
    pts = validate_points(positions, "positions")
    k = len(pts)
    out = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            out[i, j] = out[j, i] = segment_cost(pts[i], pts[j], metric=metric, center=center, radius=radius)
    return out


def movement_cost(positions, *, metric: str = "sphere", center=(0.0, 0.0, 0.0),
                  radius: float = PAPER_DETOUR_RADIUS) -> float:
    """Total length of visiting ``positions`` (K, 3) in order (0 for fewer than two)."""
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 2:
        return 0.0
    pts = validate_points(pts, "positions")
    return float(sum(
        segment_cost(pts[i], pts[i + 1], metric=metric, center=center, radius=radius)
        for i in range(len(pts) - 1)
    ))


def chamfer_distance(a, b) -> float:
    """Symmetric mean nearest-neighbour distance between clouds ``a`` (N, 3) and ``b`` (M, 3)."""
    return symmetric_chamfer(validate_points(a, "a"), validate_points(b, "b"))
