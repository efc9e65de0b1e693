"""Exact nearest-neighbour queries on 3-D point sets (float64 metres).

The registration refreshes its Chamfer correspondences a few dozen times per call and anchors
every prior point to its nearest graph nodes once, so the k-d tree is on its critical path.
:class:`Neighbours` uses ``pykdtree`` (a dependency of the project; LGPL-3.0, used as an
installed library) when it can be imported: its queries are about twice as fast as scipy's
``cKDTree`` on one core, and it spreads large queries over the cores with OpenMP
(``OMP_NUM_THREADS`` caps the threads). Without it, scipy's ``cKDTree`` answers the same
queries. Both are exact, so the two differ at most in which of several equidistant points
(duplicates) they return.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

try:  # pragma: no branch - exercised by whichever backend is installed
    from pykdtree.kdtree import KDTree as _PyKDTree
except ImportError:  # pragma: no cover - the fallback
    _PyKDTree = None

__all__ = ["Neighbours", "BACKEND", "symmetric_chamfer"]

BACKEND = "pykdtree" if _PyKDTree is not None else "scipy"


class Neighbours:
    """A k-d tree over ``points (N, 3)`` (N >= 1) answering exact k-nearest queries.

    ``backend``: ``"auto"`` (pykdtree when installed), ``"pykdtree"`` or ``"scipy"``.
    """

    def __init__(self, points: np.ndarray, *, backend: str = "auto"):
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"points must be a non-empty (N, 3) array, got shape {points.shape}")
        if backend == "auto":
            backend = BACKEND
        if backend == "pykdtree" and _PyKDTree is None:
            raise ValueError("backend 'pykdtree' requested but pykdtree is not installed")
        if backend not in ("pykdtree", "scipy"):
            raise ValueError(f"backend must be 'auto', 'pykdtree' or 'scipy', got {backend!r}")
        self.backend = backend
        self.size = len(points)
        self._tree = _PyKDTree(points) if backend == "pykdtree" else cKDTree(points)

    def query(self, x: np.ndarray, k: int = 1, *, distance_upper_bound: float | None = None):
        """Distances and indices of the ``k`` nearest points to each row of ``x (M, 3)``.

        Shapes ``(M,)`` for ``k == 1``, else ``(M, k)``, nearest first; indices int64.
        Neighbours farther than ``distance_upper_bound`` come back as distance ``inf`` and
        index ``self.size`` (scipy's convention).
        """
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 3)
        if k < 1 or k > self.size:
            raise ValueError(f"k must be in 1..{self.size}, got {k}")
        bound = np.inf if distance_upper_bound is None else float(distance_upper_bound)
        if len(x) == 0:
            shape = (0,) if k == 1 else (0, k)
            return np.zeros(shape), np.zeros(shape, dtype=np.int64)
        if self.backend == "pykdtree":
            dist, index = self._tree.query(x, k=k, distance_upper_bound=None if np.isinf(bound) else bound)
            index = index.astype(np.int64)
            if not np.isinf(bound):
                index[~np.isfinite(dist)] = self.size
        else:
            dist, index = self._tree.query(x, k=k, distance_upper_bound=bound)
            index = np.asarray(index, dtype=np.int64)
        return dist, index


def symmetric_chamfer(a: np.ndarray, b: np.ndarray, tree_a: Neighbours | None = None,
                      tree_b: Neighbours | None = None) -> float:
    """Symmetric Chamfer distance: the mean of the two mean nearest-neighbour distances between
    ``a (N, 3)`` and ``b (M, 3)`` (metres in, metres out). ``tree_a`` / ``tree_b``: trees over
    ``a`` / ``b`` when already built."""
    tree_a = Neighbours(a) if tree_a is None else tree_a
    tree_b = Neighbours(b) if tree_b is None else tree_b
    return 0.5 * (float(tree_b.query(a)[0].mean()) + float(tree_a.query(b)[0].mean()))
