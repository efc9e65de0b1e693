"""Visibility model (tpvp.visibility) against naive references on small seeded scenes."""

import itertools

import numpy as np
import pytest

from tpvp.sim.camera import Camera
from tpvp.viewspace import View, look_at, sphere
from tpvp.visibility import GRID_SHIFTS, compute_visibility, surface_voxels

VOXEL = 0.004


def _naive_surface(points, size):
    keys = {tuple(k) for k in np.floor(points / size).astype(int)}
    out = {}
    for k in keys:
        out[k] = any((k[0] + dx, k[1] + dy, k[2] + dz) not in keys
                     for dx, dy, dz in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
    return out


def _ray_box_entry(origin, direction, lo, hi):
    """Entry distance of a ray into an axis-aligned box (inf when missed); slab method."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origin) / direction
        t2 = (hi - origin) / direction
    tmin = np.nanmax(np.minimum(t1, t2))
    tmax = np.nanmin(np.maximum(t1, t2))
    return tmin if tmax >= max(tmin, 0.0) else np.inf


def _naive_seen(centers, targets, view, camera):
    """Indices (into targets) seen: in frustum and the first cube along the ray is its own."""
    seen = []
    for i, target in enumerate(targets):
        if not camera.in_frustum(target[None], view)[0]:
            continue
        d = target - view.position
        d = d / np.linalg.norm(d)
        entries = [_ray_box_entry(view.position, d, c - VOXEL / 2, c + VOXEL / 2) for c in centers]
        if np.allclose(centers[int(np.argmin(entries))], target):
            seen.append(i)
    return seen


def _blob(seed, n=400):
    rng = np.random.default_rng(seed)
    core = rng.normal(scale=0.01, size=(n, 3))
    leaf = np.column_stack([rng.uniform(-0.03, 0.03, n), rng.uniform(-0.01, 0.01, n), np.full(n, 0.02)])
    return np.vstack([core, leaf])


@pytest.mark.parametrize("seed", range(3))
def test_surface_voxels_match_naive_neighbour_test(seed):
    points = _blob(seed)
    centers, surface = surface_voxels(points, VOXEL)
    naive = _naive_surface(points, VOXEL)
    keys = [tuple(k) for k in np.floor(centers / VOXEL).astype(int)]
    assert set(keys) == set(naive)
    assert [naive[k] for k in keys] == surface.tolist()


def test_surface_voxels_on_a_shifted_grid_are_those_of_the_shifted_points():
    points = _blob(3)
    origin = np.array([0.5, 0.0, 0.5]) * VOXEL
    centers, surface = surface_voxels(points, VOXEL, origin=origin)
    naive = _naive_surface(points - origin, VOXEL)
    keys = [tuple(k) for k in np.rint((centers - origin) / VOXEL - 0.5).astype(int)]
    assert set(keys) == set(naive)
    assert [naive[k] for k in keys] == surface.tolist()
    np.testing.assert_allclose(centers, origin + (np.array(keys) + 0.5) * VOXEL)


def test_grid_shifts_stack_the_surface_voxels_of_each_grid():
    points = _blob(0)
    views = list(sphere(16, radius=0.3))
    one = compute_visibility(points, views, voxel_size=VOXEL, table=True)
    four = compute_visibility(points, views, voxel_size=VOXEL, table=True, grid_shifts=4)
    assert one.grid is None
    counts = np.bincount(four.grid)
    assert len(counts) == 4 and four.matrix.shape == (16, counts.sum()) and four.matrix.dtype == bool
    # the first grid is the one-grid model, column for column
    assert (four.matrix[:, :counts[0]] != one.matrix).nnz == 0
    np.testing.assert_array_equal(four.centers[:counts[0]], one.centers)
    # every other grid: its own surface voxels, seen as the ray casting of that grid alone decides
    for k, shift in enumerate(GRID_SHIFTS[4]):
        origin = np.asarray(shift) * VOXEL
        centers, surface = surface_voxels(points, VOXEL, origin=origin)
        np.testing.assert_allclose(four.centers[four.grid == k], centers[surface])
    assert len({tuple(np.round(c, 9)) for c in four.centers[four.grid == 1]}
               & {tuple(np.round(c, 9)) for c in one.centers}) == 0  # a different grid


def test_grid_shift_columns_match_naive_ray_box_casting():
    points = _blob(1, n=60)
    views = list(sphere(8, radius=0.3))
    camera = Camera()
    vis = compute_visibility(points, views, voxel_size=VOXEL, camera=camera, grid_shifts=2)
    origin = np.asarray(GRID_SHIFTS[2][1]) * VOXEL
    centers, surface = surface_voxels(points, VOXEL, origin=origin)
    block = vis.matrix[:, vis.grid == 1].tocsr()
    for v, view in enumerate(views):
        got = block[v].indices.tolist()
        naive = _naive_seen(centers, centers[surface], view, camera)
        assert len(set(got) ^ set(naive)) <= max(2, len(naive) // 20), (v, got, naive)


@pytest.mark.parametrize("shifts", [0, 5])
def test_grid_shifts_out_of_range_is_rejected(shifts):
    with pytest.raises(ValueError, match="grid_shifts"):
        compute_visibility(_blob(0), list(sphere(4, radius=0.3)), voxel_size=VOXEL, grid_shifts=shifts)


def test_solid_cube_has_hollow_surface():
    g = (np.arange(5) + 0.5) * VOXEL
    points = np.array(list(itertools.product(g, g, g)))
    centers, surface = surface_voxels(points, VOXEL)
    assert len(centers) == 125 and surface.sum() == 125 - 27


@pytest.mark.parametrize("seed", range(2))
def test_visibility_matches_naive_ray_box_casting(seed):
    points = _blob(seed, n=60)
    views = list(sphere(8, radius=0.3))
    camera = Camera()
    vis = compute_visibility(points, views, voxel_size=VOXEL, camera=camera)
    centers, surface = surface_voxels(points, VOXEL)
    assert np.allclose(vis.centers, centers[surface])
    for v, view in enumerate(views):
        got = vis.matrix[v].indices.tolist()
        naive = _naive_seen(centers, vis.centers, view, camera)
        # ray / edge ties may be decided either way: allow a voxel or two of disagreement
        assert len(set(got) ^ set(naive)) <= max(2, len(naive) // 20), (v, got, naive)


def test_occluding_wall_hides_what_is_behind_it():
    g = (np.arange(-4, 5) + 0.5) * VOXEL
    wall = np.array([[x, 0.0, z] for x in g for z in g])  # plane y = 0 (one voxel thick)
    hidden = np.array([[0.0, 0.02, 0.0]])  # behind the wall seen from -y
    front = View("front", np.array([0, -0.4, 0.0]), look_at([0, -0.4, 0.0], [0, 0, 0]))
    back = View("back", np.array([0, 0.4, 0.0]), look_at([0, 0.4, 0.0], [0, 0, 0]))
    vis = compute_visibility(np.vstack([wall, hidden]), [front, back], voxel_size=VOXEL)
    hidden_idx = int(np.argmin(np.linalg.norm(vis.centers - hidden, axis=1)))
    assert hidden_idx not in vis.matrix[0].indices
    assert hidden_idx in vis.matrix[1].indices


def test_table_blocks_views_from_below():
    points = _blob(0)
    below = View("below", np.array([0, 0, -0.4]), look_at([0, 0, -0.4], [0, 0, 0]))
    open_ = compute_visibility(points, [below], voxel_size=VOXEL)
    tabled = compute_visibility(points, [below], voxel_size=VOXEL, table=True)
    assert open_.matrix.nnz > 0 and tabled.matrix.nnz == 0


def test_view_inside_the_plant_is_rejected():
    points = _blob(1)
    inside = View("inside", np.zeros(3), look_at([0, 0, 0], [1, 0, 0]))
    with pytest.raises(ValueError, match="inside"):
        compute_visibility(points, [inside], voxel_size=VOXEL)


def test_no_views_is_rejected():
    with pytest.raises(ValueError):
        compute_visibility(_blob(0), [], voxel_size=VOXEL)


def test_almost_every_surface_voxel_of_a_solid_ball_is_seen_from_a_sphere():
    g = (np.arange(-6, 6) + 0.5) * VOXEL
    grid = np.array(list(itertools.product(g, g, g)))
    points = grid[np.linalg.norm(grid, axis=1) < 0.022]  # a solid ball
    vis = compute_visibility(points, list(sphere(32, radius=0.4)), voxel_size=VOXEL)
    assert vis.seeable.all()
