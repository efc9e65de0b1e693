"""Metrics on hand-computed cases."""

import math

import numpy as np
import pytest
import scipy.sparse as sp

from tpvp import viewspace as vs
from tpvp.data.series import paper_pairs
from tpvp.metrics import (chamfer_distance, expected_coverage, movement_cost, segment_cost, surface_coverage,
                          views_coverage)
from tpvp.sim.scanner import GroundTruth, Scanner


def test_coverage_is_full_with_every_view_of_the_space():
    pair = paper_pairs(quick=True)[-1]
    gt = GroundTruth.from_points(pair.current)
    for space, table in ((vs.sphere(), False), (vs.hemisphere(), True)):
        scanner = Scanner(gt, table=table)
        _, seen = scanner.capture_many(space)
        assert surface_coverage(seen, scanner.visibility(space)) == 1.0
        one = surface_coverage(scanner.capture(space[0]).voxel_ids, scanner.visibility(space))
        assert 0.05 < one < 0.6


def test_coverage_counts_unique_visible_voxels_only():
    vis = sp.csr_matrix(np.array([[1, 1, 0, 0], [0, 1, 1, 0]], dtype=bool))  # voxel 3 invisible
    assert surface_coverage([0, 0, 1], vis) == pytest.approx(2 / 3)
    assert surface_coverage([3], vis) == 0.0
    assert views_coverage([1], vis) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="lie in"):
        surface_coverage([4], vis)
    with pytest.raises(ValueError, match="undefined"):
        surface_coverage([0], sp.csr_matrix((2, 3), dtype=bool))


def test_euclidean_movement():
    pts = [[0, 0, 0], [3, 4, 0], [3, 4, 12]]
    assert movement_cost(pts, metric="euclidean") == pytest.approx(17.0)
    assert movement_cost(pts[:1]) == 0.0


def test_sphere_detour_follows_the_arc():
    r = 0.2
    a, b = np.array([0.4, 0, 0]), np.array([-0.4, 0, 0])
    # Antipodal views: tangent + half circle minus the tangent angles + tangent.
    tangent = math.sqrt(0.4**2 - r**2)
    alpha = math.acos(r / 0.4)
    expected = 2 * tangent + r * (math.pi - 2 * alpha)
    assert segment_cost(a, b, radius=r) == pytest.approx(expected)
    assert segment_cost(a, b, metric="euclidean") == pytest.approx(0.8)
    # A move that misses the ball stays straight.
    c = np.array([0.4, 0.4, 0])
    assert segment_cost(a, c, radius=r) == pytest.approx(0.4)
    # A move that just cuts the ball is longer than straight, shorter than straight + 2r.
    d = np.array([0.0, 0.4, 0])
    straight = np.linalg.norm(a - d)
    assert straight < segment_cost(a, d, radius=0.3) < straight + 0.6
    e = np.array([-0.4, 0.4, 0])
    assert movement_cost([a, c, e], radius=r) == pytest.approx(0.4 + 0.8)
    with pytest.raises(ValueError, match="inside the detour ball"):
        segment_cost([0.1, 0, 0], b, radius=r)
    with pytest.raises(ValueError, match="unknown movement metric"):
        segment_cost(a, b, metric="manhattan")


def test_chamfer():
    a = np.zeros((1, 3))
    b = np.array([[1.0, 0, 0], [3.0, 0, 0]])
    assert chamfer_distance(a, b) == pytest.approx(0.5 * (1.0 + 2.0))
    assert chamfer_distance(b, b) == 0.0
    with pytest.raises(ValueError, match="empty"):
        chamfer_distance(a, np.zeros((0, 3)))


def test_expected_coverage_under_dropout():
    # voxel 0: views 0 and 1; voxel 1: view 0; voxel 2: view 2; voxel 3: no view (not counted)
    vis = sp.csr_matrix(np.array([[1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0]], dtype=bool))
    assert expected_coverage(vis, 0.1) == pytest.approx((0.99 + 0.9 + 0.9) / 3)
    assert expected_coverage(vis, 0.1, [0]) == pytest.approx((0.9 + 0.9 + 0.0) / 3)
    assert expected_coverage(vis, 0.0, [0, 1]) == pytest.approx(views_coverage([0, 1], vis))
    assert expected_coverage(vis, 0.5, []) == 0.0
    with pytest.raises(ValueError, match="dropout must be in"):
        expected_coverage(vis, 1.0)
