"""View spaces: the paper's files, poses, conventions and bad input."""

import numpy as np
import pytest

from tpvp import viewspace as vs
from tpvp.viewspace import View, look_at, matrix_to_quaternion, quaternion_to_matrix


def read_shared(path):
    lines = path.read_text().split("\n")
    return np.array([[float(v) for v in line.split()] for line in lines[1: int(lines[0]) + 1]])


def test_paper_view_spaces_match_the_shared_files(shared_plants):
    root = shared_plants.parent / "viewspaces"
    sphere, hemi = vs.sphere(), vs.hemisphere()
    assert len(sphere) == 63 and len(hemi) == 32
    expected = read_shared(root / "view_space_sphere63.txt")
    np.testing.assert_allclose(sphere.positions, expected / np.linalg.norm(expected, axis=1, keepdims=True) * 0.4,
                               atol=1e-6)
    np.testing.assert_allclose(hemi.positions, sphere.positions[:32], atol=2e-6)  # file has fewer digits
    np.testing.assert_allclose(expected, sphere.positions, atol=2e-6)
    # Same points as Sloane's 63-point packing, radius 0.4.
    pack = np.loadtxt(root / "pack.3.63.txt").reshape(-1, 3) * 0.4
    dist = np.linalg.norm(sphere.positions[:, None] - pack[None], axis=2).min(axis=1)
    assert dist.max() < 1e-5


def test_initial_views_have_the_papers_elevations():
    s = vs.sphere()
    elevation = {name: np.degrees(np.arcsin(s.get(i).position[2] / 0.4)) for name, i in vs.PAPER_INITIAL_VIEWS.items()}
    assert elevation == pytest.approx({"near_horizontal": 6.6, "oblique": 47.8, "near_top": 76.7}, abs=0.1)


@pytest.mark.parametrize("space", [vs.sphere(), vs.hemisphere(), vs.sphere(20, radius=0.6, center=(1, 2, 3)),
                                   vs.hemisphere(50), vs.sphere(100)])
def test_every_view_looks_at_the_centre_in_the_optical_frame(space):
    for view in space:
        r = view.rotation
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)
        to_centre = space.center - view.position
        np.testing.assert_allclose(r[:, 2], to_centre / np.linalg.norm(to_centre), atol=1e-9)
        # roll convention: image x horizontal, image y points down
        if abs(r[2, 2]) < 1 - 1e-6:
            assert abs(r[2, 0]) < 1e-9 and r[2, 1] <= 1e-9
    if space.name == "hemisphere":
        assert (space.positions[:, 2] >= space.center[2] - 1e-9).all()
    np.testing.assert_allclose(np.linalg.norm(space.positions - space.center, axis=1), space.radius, rtol=1e-6)


def test_straight_down_camera_convention():
    q = look_at([0, 0, 1], [0, 0, 0])
    r = quaternion_to_matrix(q)
    np.testing.assert_allclose(r, [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-12)


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[3] >= 0 else -q
        np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q, atol=1e-9)


def test_bad_views_and_spaces():
    with pytest.raises(ValueError, match="unit quaternion"):
        View("a", [0, 0, 1], [0, 0, 0, 2])
    with pytest.raises(ValueError, match="4 components"):
        View("a", [0, 0, 1], [0, 0, 1])
    with pytest.raises(ValueError, match="NaN"):
        View("a", [0, np.nan, 1], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="non-empty string"):
        View("", [0, 0, 1], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="duplicate view ids"):
        vs.from_positions([[1, 0, 0], [0, 1, 0]], ids=["a", "a"])
    with pytest.raises(ValueError, match="at least one view"):
        vs.ViewSpace(())
    with pytest.raises(ValueError, match="not in view space"):
        vs.sphere().index("99")
    with pytest.raises(ValueError, match="coincides"):
        look_at([0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="unknown view space"):
        vs.by_name("cube")


def test_views_are_stable_ids_with_pose_equality():
    a, b = vs.sphere(), vs.sphere()
    assert a.ids == tuple(str(i) for i in range(63))
    assert a[5] == b[5] and hash(a[5]) == hash(b[5]) and a[5] != a[6]
    sub = a.subset(["3", "1"])
    assert sub.ids == ("3", "1")


# --- Poisson-disk builders -------------------------------------------------------------------

def _naive_darts(pool, r, n):
    """Dart throwing in plain Python: keep a candidate at least r from all kept before it."""
    kept = []
    for i, p in enumerate(pool):
        if all(np.linalg.norm(p - pool[j]) >= r for j in kept):
            kept.append(i)
            if len(kept) == n:
                break
    return kept


@pytest.mark.parametrize("seed", range(2))
def test_poisson_disk_is_dart_throwing_at_the_largest_spacing(seed):
    pool = np.random.default_rng(seed).uniform(0, 1, size=(600, 3))
    picked, r = vs.poisson_disk(pool, 50, volume=1.0)
    assert picked.tolist() == _naive_darts(pool, r, 50)
    d = np.linalg.norm(pool[picked][:, None] - pool[picked][None], axis=2)
    assert d[np.triu_indices(50, 1)].min() >= r
    # Within the bisection's precision r is the largest spacing that still yields 50 darts.
    assert len(_naive_darts(pool, r * 1.002, 50)) < 50


def test_poisson_disk_refuses_a_region_its_coordinates_cannot_resolve():
    # a shell centred 2.6e16 m from the origin on every axis: neighbouring floats are 4 m apart
    # there, the candidate positions collapse onto a few lattice points and no spacing > 0
    # separates 1000 of them; the builder used to bisect forever, it now says why
    with pytest.raises(ValueError, match="coincide at the precision of their coordinates"):
        vs.shell([2.6e16, 2.6e16, 2.6e16], 2.0, 4.0, n=1000)
    # the same shell near the origin is fine
    assert len(vs.shell([0.0, 0.0, 0.0], 2.0, 4.0, n=1000)) == 1000


def _local(space_positions, center, yaw_deg):
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return (space_positions - center) @ rot


@pytest.mark.parametrize("side", ["both", "left", "right"])
def test_box_views_lie_in_the_oriented_box_and_look_at_the_axis(side):
    center, size, yaw = np.array([1.0, 2.0, 0.3]), np.array([1.2, 0.8, 0.6]), 30.0
    space = vs.box(center, size, n=300, yaw_deg=yaw, side=side, target=[1.0, 2.0, 0.1],
                   aim="axis", axis_z=(0.0, 0.4), clearance=0.15, seed=3)
    assert len(space) == 300 and space.ids == tuple(str(i) for i in range(300)) and space.name == "box"
    local = _local(space.positions, center, yaw)
    assert (np.abs(local) <= size / 2 + 1e-12).all()
    if side == "left":
        assert (local[:, 1] >= 0).all()
    if side == "right":
        assert (local[:, 1] <= 0).all()
    for view in space:
        aim = np.array([1.0, 2.0, np.clip(view.position[2], 0.0, 0.4)])
        assert np.linalg.norm(view.position - aim) > 0.15  # clearance from the axis segment
        np.testing.assert_allclose(view.forward, (aim - view.position) / np.linalg.norm(aim - view.position), atol=1e-9)
        assert view.band is None


def test_shell_respects_radii_elevations_bands_and_clearance_from_points():
    plant = np.random.default_rng(0).normal(scale=0.05, size=(500, 3)) + [0, 0, 0.2]
    bands = [vs.HeightBand("low", 0.0, 0.3), vs.HeightBand("high", 0.3, 2.0)]
    space = vs.shell([0, 0, 0.2], 0.3, 0.6, n=400, min_elevation_deg=-10, max_elevation_deg=60,
                     bands=bands, points=plant, clearance=0.25, seed=1)
    rel = space.positions - [0, 0, 0.2]
    dist = np.linalg.norm(rel, axis=1)
    assert ((dist >= 0.3 - 1e-12) & (dist <= 0.6 + 1e-12)).all()
    elevation = np.degrees(np.arcsin(rel[:, 2] / dist))
    assert elevation.min() >= -10 - 1e-9 and elevation.max() <= 60 + 1e-9
    assert np.linalg.norm(space.positions[:, None] - plant[None], axis=2).min() >= 0.25
    labels = [v.band for v in space]
    assert set(labels) == {"low", "high"} and len(space) == 400
    for v in space:
        assert v.id.startswith(v.band + ":")
        assert (v.position[2] < 0.3) == (v.band == "low")
        np.testing.assert_allclose(v.forward, -rel[space.index(v.id)] / dist[space.index(v.id)], atol=1e-9)
    # Shares follow the bands' volumes: the high band holds most of the shell above z = 0.3.
    assert labels.count("high") > labels.count("low") > 0


def test_builders_are_seeded_with_stable_ids():
    a = vs.box([0, 0, 0], [1, 1, 1], n=200, clearance=0.2, seed=5)
    b = vs.box([0, 0, 0], [1, 1, 1], n=200, clearance=0.2, seed=5)
    c = vs.box([0, 0, 0], [1, 1, 1], n=200, clearance=0.2, seed=6)
    assert a.views == b.views
    assert not np.allclose(a.positions, c.positions)


def test_builders_refuse_bad_input():
    with pytest.raises(ValueError, match="size"):
        vs.box([0, 0, 0], [1, 0, 1], n=10)
    with pytest.raises(ValueError, match="side"):
        vs.box([0, 0, 0], [1, 1, 1], n=10, side="top")
    with pytest.raises(ValueError, match="inner_radius"):
        vs.shell([0, 0, 0], 0.5, 0.4, n=10)
    with pytest.raises(ValueError, match="elevation"):
        vs.shell([0, 0, 0], 0.1, 0.4, n=10, min_elevation_deg=30, max_elevation_deg=20)
    with pytest.raises(ValueError, match="n must be"):
        vs.shell([0, 0, 0], 0.1, 0.4, n=0)
    with pytest.raises(ValueError, match="aim"):
        vs.shell([0, 0, 0], 0.1, 0.4, n=10, aim="up")
    with pytest.raises(ValueError, match="no candidate position"):
        vs.shell([0, 0, 0], 0.1, 0.4, n=10, clearance=1.0)
    with pytest.raises(ValueError, match="labels must be unique"):
        vs.shell([0, 0, 0], 0.1, 0.4, n=10, bands=[vs.HeightBand("a", 0, 1), vs.HeightBand("a", 1, 2)])
    with pytest.raises(ValueError, match="z_min < z_max"):
        vs.HeightBand("a", 1.0, 1.0)
    with pytest.raises(ValueError, match="band must be a non-empty string"):
        View("v", [0, 0, 1], [0, 0, 0, 1], band="")
    with pytest.raises(ValueError, match="kind must be one of"):
        vs.build("cone", center=[0, 0, 0])


def _poses(*orientations):
    return [(f"v{i}", [0.4, 0.1 * i, 0.1], q) for i, q in enumerate(orientations)]


@pytest.mark.parametrize("bad, norm", [([0, 0, 0, 2], "2"), ([0, 0, 0, 0], None), ([0.5, 0, 0, 0.5], "0.707107"),
                                       ([0, 0, 0, 1.0011], "1.0011")])
def test_a_requested_view_that_is_not_a_unit_quaternion_is_refused_naming_it(bad, norm):
    from tpvp.errors import InputError

    with pytest.raises(InputError) as info:
        vs.requested_view_space(poses=_poses([0, 0, 0, 1], bad))
    assert info.value.code == "invalid_orientation"
    what = "it is the zero quaternion" if norm is None else f"its norm is {norm} "
    assert str(info.value).startswith(f"views[1] (id 'v1') orientation must be a unit quaternion (x, y, z, w); {what}")
    assert info.value.details["norm"] == pytest.approx(float(np.linalg.norm(bad)))


def test_a_requested_view_within_float_noise_of_unit_is_normalised():
    space = vs.requested_view_space(poses=_poses([0, 0, 0, 1.0009], [0, 0, -0.7072, 0.7072]))
    np.testing.assert_allclose(space[0].orientation, [0, 0, 0, 1])
    np.testing.assert_allclose(space[1].orientation, [0, 0, -2 ** -0.5, 2 ** -0.5])


def test_rotation_about_z_keeps_heights_and_radii():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    rot = vs.rotate_z(pts, 45.0)
    np.testing.assert_allclose(rot[:, 2], pts[:, 2])
    np.testing.assert_allclose(np.linalg.norm(rot[:, :2], axis=1), np.linalg.norm(pts[:, :2], axis=1))
    np.testing.assert_allclose(vs.rotate_z(rot, -45.0), pts, atol=1e-12)
    np.testing.assert_allclose(vs.rotate_z([[1.0, 0.0, 0.5]], 90.0), [[0.0, 1.0, 0.5]], atol=1e-15)
    np.testing.assert_allclose(vs.rotation_z(30.0) @ vs.rotation_z(-30.0), np.eye(3), atol=1e-15)
