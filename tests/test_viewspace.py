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
