"""Exact nearest neighbours: both backends answer the same queries."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from tpvp import neighbours
from tpvp.neighbours import Neighbours

BACKENDS = ["scipy"] + (["pykdtree"] if neighbours.BACKEND == "pykdtree" else [])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("k", [1, 4])
def test_distances_and_indices_match_a_brute_force_search(backend, k):
    rng = np.random.default_rng(0)
    points, queries = rng.uniform(size=(500, 3)), rng.uniform(size=(200, 3))
    dist, index = Neighbours(points, backend=backend).query(queries, k=k)
    brute = np.linalg.norm(queries[:, None, :] - points[None, :, :], axis=2)
    order = np.sort(brute, axis=1)[:, :k]
    assert index.dtype == np.int64
    assert dist.shape == index.shape == ((200,) if k == 1 else (200, k))
    np.testing.assert_allclose(dist.reshape(200, k), order, rtol=1e-12)
    np.testing.assert_allclose(np.take_along_axis(brute, index.reshape(200, k), 1), order, rtol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_upper_bound_follows_scipys_convention(backend):
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    dist, index = Neighbours(points, backend=backend).query(np.array([[0.1, 0, 0], [5.0, 5, 5]]),
                                                            distance_upper_bound=0.5)
    assert dist[0] == pytest.approx(0.1) and index[0] == 0
    assert np.isinf(dist[1]) and index[1] == 2
    reference = cKDTree(points).query(np.array([[5.0, 5, 5]]), distance_upper_bound=0.5)
    assert reference[1][0] == 2


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="non-empty"):
        Neighbours(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="backend"):
        Neighbours(np.zeros((3, 3)), backend="faiss")
    with pytest.raises(ValueError, match="k must be"):
        Neighbours(np.zeros((3, 3))).query(np.zeros((1, 3)), k=4)
    dist, index = Neighbours(np.zeros((3, 3))).query(np.zeros((0, 3)))
    assert dist.shape == index.shape == (0,)
