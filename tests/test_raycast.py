"""The voxel ray caster against a naive exact reference, and hand-made scenes."""

import numpy as np
import pytest

from tpvp.raycast import VoxelScene, table_under, voxelize
from tpvp.sim.camera import Camera
from tpvp.sim.scanner import GroundTruth, Scanner, table_triangles
from tpvp.viewspace import View, from_positions, look_at


def naive_visible(centers, size, view, camera, occluder_z=None, occluder_box=None):
    """Per-voxel exact ray/box slab test in plain numpy: the first box entered along the ray."""
    lo, hi = centers - size / 2, centers + size / 2
    seen = []
    in_frustum = camera.in_frustum(centers, view)
    for i in np.flatnonzero(in_frustum):
        d = centers[i] - view.position
        d = d / np.linalg.norm(d)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - view.position) / d
            t2 = (hi - view.position) / d
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (t_far >= t_near) & (t_far > 0)
        t_near = np.where(hit, t_near, np.inf)
        first = int(np.argmin(t_near))
        if occluder_z is not None and d[2] != 0:
            t_plane = (occluder_z - view.position[2]) / d[2]
            x, y = (view.position + t_plane * d)[:2]
            (x0, y0), (x1, y1) = occluder_box
            if 0 < t_plane < t_near[first] and x0 <= x <= x1 and y0 <= y <= y1:
                continue
        # Exact ties (ray through a shared face or edge) may go either way.
        if first == i or abs(t_near[first] - t_near[i]) < 1e-6:
            seen.append(i)
    return np.array(seen, dtype=np.int64)


def random_scene(seed, n=150, size=0.01):
    rng = np.random.default_rng(seed)
    # A sparse blob of voxels on a grid, so occlusions happen.
    keys = rng.integers(-6, 6, size=(n, 3))
    return voxelize(keys * size + size / 2, size), size


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_visible_matches_naive_reference(seed):
    centers, size = random_scene(seed)
    scene = VoxelScene(centers, size)
    camera = Camera()
    views = from_positions(np.random.default_rng(seed + 10).normal(size=(6, 3)) * 0.3 + [0, 0, 0.01])
    total = 0
    for view in views:
        if np.linalg.norm(view.position) < 0.15:
            continue
        fast = scene.visible(view, camera)
        ref = naive_visible(centers, size, view, camera)
        total += len(ref)
        # float32 rays in Embree vs float64 here: allow a disagreement only on near-ties.
        diff = np.setxor1d(fast, ref)
        assert len(diff) <= max(1, 0.01 * len(ref)), (view.id, len(fast), len(ref), diff)
    assert total > 0


def test_cube_seen_from_six_axis_views_shows_expected_faces():
    size = 0.01
    keys = np.array([[x, y, z] for x in range(3) for y in range(3) for z in range(3)])
    centers = (keys - 1) * size  # a 3x3x3 solid cube of voxels centred at the origin
    scene = VoxelScene(centers, size)
    camera = Camera()
    for axis in range(3):
        for sign in (-1, 1):
            position = np.zeros(3)
            position[axis] = sign * 0.4
            view = View("v", position, look_at(position, [0, 0, 0]))
            seen = scene.visible(view, camera)
            # Rays to face-centre voxels of the near face hit them; everything behind is hidden.
            near_face = np.flatnonzero(np.isclose(centers[:, axis], sign * size))
            assert set(seen) <= set(near_face)
            centre_of_face = np.flatnonzero(np.isclose(centers[:, axis], sign * size)
                                            & (np.abs(centers).sum(axis=1) <= size + 1e-9))
            assert set(centre_of_face) <= set(seen)
            assert not np.isclose(centers[seen, axis], 0).any()


def test_occluder_hides_what_is_behind_it():
    size = 0.004
    centers = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.05]])  # one voxel above the other
    scene = VoxelScene(centers, size)
    top = View("top", [0, 0, 0.4], look_at([0, 0, 0.4], [0, 0, 0]))
    assert list(scene.visible(top)) == [0]
    side = View("side", [0.4, 0, -0.025], look_at([0.4, 0, -0.025], [0, 0, -0.025]))
    assert list(scene.visible(side)) == [0, 1]


def test_voxel_outside_frustum_or_range_is_not_seen():
    centers = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0, 0.5]])
    scene = VoxelScene(centers, 0.004)
    view = View("v", [0, 0, 0.4], look_at([0, 0, 0.4], [0, 0, 0]))
    # (0.3, 0, 0) is 37 degrees off-axis: outside the 1280-px-wide frustum's 35-degree half angle;
    # (0, 0, 0.5) is behind the camera.
    assert list(scene.visible(view)) == [0]
    short = Camera(max_range=0.3)
    assert list(scene.visible(view, short)) == []


def test_table_plane_occludes_from_below_and_is_never_reported():
    gt = GroundTruth.from_points(np.array([[0.0, 0.0, 0.01], [0.05, 0.0, 0.01]]))
    below = View("below", [0.0, 0.0, -0.4], look_at([0, 0, -0.4], [0, 0, 0]))
    assert len(Scanner(gt).capture(below).voxel_ids) == 2
    assert len(Scanner(gt, table=True).capture(below).voxel_ids) == 0
    tri = table_triangles(gt)
    assert tri.shape == (2, 3, 3) and np.ptp(tri[..., 0]) == pytest.approx(0.4)


def test_table_agrees_with_naive_reference():
    centers, size = random_scene(5, n=100, size=0.006)
    gt = GroundTruth(centers, size)
    scanner = Scanner(gt, table=True)
    tri = table_triangles(gt)
    z = tri[0, 0, 2]
    box = (tri[..., :2].reshape(-1, 2).min(axis=0), tri[..., :2].reshape(-1, 2).max(axis=0))
    views = from_positions(np.array([[0.3, 0.1, -0.2], [0.05, 0.0, -0.4], [0.1, -0.35, 0.1], [-0.2, 0.2, 0.25]]))
    hidden = 0
    for view in views:
        fast = scanner.capture(view).voxel_ids
        ref = naive_visible(centers, size, view, scanner.camera, occluder_z=z, occluder_box=box)
        assert len(np.setxor1d(fast, ref)) <= max(1, 0.01 * len(ref))
        hidden += len(naive_visible(centers, size, view, scanner.camera)) - len(ref)
    assert hidden > 0  # the table really hid something


def test_noise_and_dropout_are_seeded_and_bounded():
    centers, size = random_scene(3)
    gt = GroundTruth(centers, size)
    view = View("v", [0.4, 0, 0], look_at([0.4, 0, 0], [0, 0, 0]))
    exact = Scanner(gt).capture(view)
    noisy = Scanner(gt, noise_std=0.001, dropout=0.3, seed=7).capture(view)
    again = Scanner(gt, noise_std=0.001, dropout=0.3, seed=7).capture(view)
    np.testing.assert_array_equal(noisy.points, again.points)
    assert set(noisy.voxel_ids) <= set(exact.voxel_ids)
    assert 0.4 * len(exact.voxel_ids) < len(noisy.voxel_ids) < 0.95 * len(exact.voxel_ids)
    offsets = np.linalg.norm(noisy.points - gt.centers[noisy.voxel_ids], axis=1)
    assert 0 < offsets.mean() < 0.003
    with pytest.raises(ValueError, match="dropout"):
        Scanner(gt, dropout=1.0)


def _one_ray_per_candidate(scene, views, camera, among):
    """The visibility rule without any cull: every in-frustum candidate's ray is cast, one view
    at a time (the caster as it was before the entry-face cull and the batched casts)."""
    rows = []
    for view in views:
        candidates = among[camera.in_frustum(scene.centers[among], view)]
        hit, _ = scene.first_hits(view.position, scene.centers[candidates])
        rows.append(candidates[hit == candidates])
    return rows


@pytest.mark.parametrize("space,table", [("hemisphere", True), ("sphere", False)])
def test_culled_batched_casts_equal_one_ray_per_candidate_on_paper_spaces(space, table):
    from tpvp.data.series import bundled_series, series_pairs
    from tpvp.viewspace import by_name
    from tpvp.visibility import surface_voxels

    camera = Camera()
    for series in bundled_series():
        plant = series_pairs(series, last=1)[0].current
        for size in (0.002, 0.004):
            centers, surface = surface_voxels(plant, size)
            among = np.flatnonzero(surface)
            occ = table_under(centers, size, 0.4) if table else None
            scene = VoxelScene(centers, size, occluders=occ)
            views = list(by_name(space))
            fast = scene.visible_rows(views, camera, among=among, max_rays=5000)  # several blocks
            slow = _one_ray_per_candidate(scene, views, camera, among)
            assert sum(len(r) for r in slow) > 1000
            for f, s in zip(fast, slow, strict=True):
                np.testing.assert_array_equal(f, s)


@pytest.mark.parametrize("workers", [2, 3, 4])
def test_views_split_over_threads_give_the_rows_of_one_thread(workers):
    from tpvp.data.series import bundled_series, series_pairs
    from tpvp.viewspace import by_name
    from tpvp.visibility import surface_voxels

    plant = series_pairs(bundled_series()[0], last=1)[0].current
    centers, surface = surface_voxels(plant, 0.002)
    scene = VoxelScene(centers, 0.002)
    views = list(by_name("sphere")) * 9  # 567 views: up to 4 parts of at least 128
    one = scene.visible_rows(views, among=np.flatnonzero(surface), workers=1)
    split = scene.visible_rows(views, among=np.flatnonzero(surface), workers=workers, max_rays=5000)
    assert len(split) == len(views) and sum(len(r) for r in one) > 1000
    for a, b in zip(one, split, strict=True):
        np.testing.assert_array_equal(a, b)


def test_entry_face_cull_applies_only_on_the_grid():
    centers = voxelize(np.random.default_rng(4).normal(scale=0.01, size=(300, 3)), 0.002)
    assert VoxelScene(centers, 0.002)._blocked is not None
    assert VoxelScene(centers + 0.0003, 0.002)._blocked is None  # off-grid: no cull, still exact
    shifted = centers + 0.001  # half a voxel: on the grid anchored at (0.001, 0.001, 0.001)
    assert VoxelScene(shifted, 0.002)._blocked is None
    assert VoxelScene(shifted, 0.002, origin=[0.001, 0.001, 0.001])._blocked is not None


def test_culled_casts_on_a_shifted_grid_equal_one_ray_per_candidate():
    from tpvp.data.series import bundled_series, series_pairs
    from tpvp.viewspace import by_name
    from tpvp.visibility import surface_voxels

    plant = series_pairs(bundled_series()[0], last=1)[0].current
    origin = np.array([0.001, 0.0, 0.001])
    centers, surface = surface_voxels(plant, 0.002, origin=origin)
    among = np.flatnonzero(surface)
    scene = VoxelScene(centers, 0.002, origin=origin)
    assert scene._blocked is not None  # the cull runs
    views = list(by_name("sphere"))
    fast = scene.visible_rows(views, Camera(), among=among)
    slow = _one_ray_per_candidate(scene, views, Camera(), among)
    assert sum(len(r) for r in slow) > 1000
    for f, s in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(f, s)
