"""The camera model (tpvp.sim.camera): plumb_bob projection, presets, bad input, reach check."""

import math

import numpy as np
import pytest

from tpvp.sim.camera import PRESETS, Camera, camera_from, check_reach
from tpvp.viewspace import View, hemisphere


def _plumb_bob(x, y, k1, k2, p1, p2, k3):
    """One normalised point through the plumb_bob model, written out term by term."""
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def test_projection_matches_the_plumb_bob_formula_point_by_point():
    coeffs = (0.08, -0.02, 0.001, -0.0015, 0.004)
    camera = Camera(640, 480, 500.0, 510.0, 320.5, 240.5, distortion=coeffs)
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 200), rng.uniform(-0.2, 0.2, 200), rng.uniform(0.3, 1.0, 200)])
    uv = camera.project(pts)
    for (x, y, z), (u, v) in zip(pts, uv):
        xd, yd = _plumb_bob(x / z, y / z, *coeffs)
        assert u == pytest.approx(500.0 * xd + 320.5, abs=1e-9)
        assert v == pytest.approx(510.0 * yd + 240.5, abs=1e-9)


def test_zero_distortion_is_the_pinhole_model():
    pts = np.array([[0.1, -0.05, 0.5], [0.0, 0.0, 1.0]])
    uv = Camera().project(pts)
    np.testing.assert_allclose(uv[0], [915.607 * 0.2 + 647.145, 913.327 * -0.1 + 372.515])
    np.testing.assert_allclose(uv[1], [647.145, 372.515])


def test_points_beyond_the_fold_back_radius_are_not_in_view():
    # k1 = -0.5: r (1 - 0.5 r^2) peaks at r = sqrt(2/3); a point far off axis folds back into the
    # image under the polynomial but a real lens cannot see it.
    camera = Camera(1280, 720, 300.0, 300.0, 640.0, 360.0, max_range=5.0, distortion=(-0.5, 0, 0, 0, 0))
    view = View("v", np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))  # optical z = world z
    near_axis, folded = np.array([[0.5, 0.0, 1.0]]), np.array([[1.6, 0.0, 1.0]])
    assert 0 <= camera.project(folded)[0, 0] < 1280  # inside the image by the formula ...
    assert not camera.in_frustum(folded, view)[0]    # ... but not seen
    assert camera.in_frustum(near_axis, view)[0]


def test_presets_carry_the_published_field_of_view_and_range():
    assert PRESETS["paper"] == Camera()
    fov = {"realsense_d435": (87, 58, 0.3, 3.0), "realsense_d405": (87, 58, 0.07, 0.5),
           "azure_kinect_nfov": (75, 65, 0.5, 3.86)}
    for name, (h, v, lo, hi) in fov.items():
        cam = Camera.preset(name)
        assert math.degrees(2 * math.atan(cam.width / 2 / cam.fx)) == pytest.approx(h, abs=0.05)
        assert math.degrees(2 * math.atan(cam.height / 2 / cam.fy)) == pytest.approx(v, abs=0.05)
        assert (cam.min_range, cam.max_range) == (lo, hi)
    assert camera_from("realsense_d405") is PRESETS["realsense_d405"]
    assert camera_from(None) == Camera()
    full = camera_from(PRESETS["azure_kinect_nfov"].to_dict())
    assert full == PRESETS["azure_kinect_nfov"]


@pytest.mark.parametrize("fields, name", [
    ({"fx": 0.0}, "camera.fx"), ({"fy": -3.0}, "camera.fy"), ({"width": 0}, "camera.width"),
    ({"height": -1}, "camera.height"), ({"min_range": 1.0, "max_range": 1.0}, "camera.min_range"),
    ({"min_range": 2.0, "max_range": 1.0}, "camera.min_range"), ({"distortion": [0.1, 0, 0, 0]}, "camera.distortion"),
    ({"distortion": [0.1, 0, 0, 0, 0, 0]}, "camera.distortion"), ({"min_range": -0.1}, "camera.min_range"),
])
def test_bad_camera_names_the_field(fields, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        camera_from({**Camera().to_dict(), **fields})


def test_unknown_preset_and_unknown_field_are_refused():
    with pytest.raises(ValueError, match="camera preset must be one of"):
        camera_from("kinect_v1")
    with pytest.raises(ValueError, match=r"unknown fields \['focal'\]"):
        camera_from({"focal": 3.0})
    with pytest.raises(ValueError, match=r"missing fields \[.fx.\]"):
        camera_from({k: v for k, v in Camera().to_dict().items() if k != "fx"})


def test_a_view_space_out_of_range_everywhere_is_refused_with_the_distances():
    plant = np.random.default_rng(0).uniform(-0.05, 0.05, (300, 3))
    space = hemisphere(radius=0.4)
    check_reach(Camera(), space.positions, plant)  # the paper's setting is fine
    with pytest.raises(ValueError, match=r"range is 0\.070-0\.200 m") as err:
        check_reach(Camera(max_range=0.2, min_range=0.07), space.positions, plant)
    assert "views are 0.3" in str(err.value)
    with pytest.raises(ValueError, match="cannot see the plant"):  # every view too close
        check_reach(Camera(min_range=1.0, max_range=3.0), space.positions, plant)
    one_close = np.vstack([space.positions, [[0.0, 0.0, 0.15]]])
    check_reach(Camera(max_range=0.2), one_close, plant)  # one view in range is enough


def test_a_large_cloud_in_range_at_one_point_only_is_not_refused():
    # check_reach tests a sample of a large cloud first: the one point in range is not in it
    far = np.random.default_rng(1).uniform(-0.05, 0.05, (20000, 3)) + [5.0, 0.0, 0.0]
    cloud = np.vstack([far[:1], [[0.0, 0.0, 0.05]], far[1:]])
    views = np.array([[0.0, 0.0, 0.3]])
    check_reach(Camera(max_range=0.3), views, cloud)
    with pytest.raises(ValueError, match="cannot see the plant"):
        check_reach(Camera(max_range=0.3), views, np.delete(cloud, 1, axis=0))


def test_scaled_camera_multiplies_the_range_only():
    cam = Camera.preset("realsense_d435").scaled(2.0)
    assert (cam.min_range, cam.max_range) == (0.6, 6.0)
    assert (cam.fx, cam.width) == (PRESETS["realsense_d435"].fx, 1280)
