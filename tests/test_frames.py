"""Depth frames: checks, encodings, pixel rays and back-projection (tpvp.frames)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from tpvp.frames import (DepthFrame, camera_from_info, check_depth_image, decode_depth, encode_depth, frame_pose,
                         pixel_rays, pose_from_matrix)
from tpvp.sim.camera import Camera
from tpvp.viewspace import View, look_at

SMALL = Camera(width=64, height=48, fx=50.0, fy=52.0, cx=31.5, cy=23.5, max_range=5.0)
DISTORTED = Camera(width=64, height=48, fx=50.0, fy=52.0, cx=30.0, cy=25.0, max_range=5.0,
                   distortion=(-0.2, 0.05, 0.001, -0.002, 0.01))


def test_pixel_rays_project_back_to_their_pixels():
    for camera in (SMALL, DISTORTED):
        rays = pixel_rays(camera)
        assert rays.shape == (48, 64, 3) and not rays.flags.writeable
        uv = camera.project(rays.reshape(-1, 3).astype(np.float64))
        v, u = np.mgrid[0:48, 0:64]
        np.testing.assert_allclose(uv, np.column_stack([u.ravel(), v.ravel()]), atol=1e-4)


def test_pixel_rays_undistorted_are_the_pinhole_rays():
    rays = pixel_rays(SMALL)
    np.testing.assert_allclose(rays[0, 0], [(0 - 31.5) / 50.0, (0 - 23.5) / 52.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(rays[10, 20], [(20 - 31.5) / 50.0, (10 - 23.5) / 52.0, 1.0], rtol=1e-6)


def test_points_of_a_frame_lie_at_their_depth_along_the_pose():
    position = np.array([0.1, -0.2, 0.5])
    pose = View("a", position, look_at(position, [0.0, 0.0, 0.0]))
    depth = np.full((48, 64), 0.4, dtype=np.float32)
    frame = DepthFrame(depth, SMALL, pose)
    points = frame.points()
    cam = (points - position) @ pose.rotation
    np.testing.assert_allclose(cam[:, 2], 0.4, atol=1e-6)
    np.testing.assert_allclose(cam[:, :2] / cam[:, 2:], pixel_rays(SMALL)[..., :2].reshape(-1, 2), atol=1e-6)


def test_from_image_applies_the_depth_scale_and_no_return():
    image = np.zeros((48, 64), dtype=np.uint16)
    image[10:20, 10:30] = 1234
    frame = DepthFrame.from_image(image, SMALL, position=[0, 0, 1], orientation=[1, 0, 0, 0], depth_scale=0.001)
    assert frame.depth.dtype == np.float32
    assert frame.valid.sum() == 200
    np.testing.assert_allclose(frame.depth[15, 15], 1.234, rtol=1e-6)
    assert frame.depth[0, 0] == 0


def test_float_depth_nan_and_inf_are_no_return():
    depth = np.full((48, 64), 0.5, dtype=np.float32)
    depth[0, :] = np.nan
    depth[1, :] = np.inf
    depth[2, :] = -1.0
    out = check_depth_image(depth, SMALL)
    assert (out[:3] == 0).all() and (out[3:] == 0.5).all()


@pytest.mark.parametrize("image, message", [
    (np.zeros((48, 64), np.float32), "no valid depth"),
    (np.full((48, 64), np.nan, np.float32), "no valid depth"),
    (np.ones((47, 64), np.float32), "64 x 47 pixels but the camera's intrinsics are for 64 x 48"),
    (np.ones((48, 64), np.uint8), "dtype uint8 is not a depth image"),
    (np.ones((48, 64), np.float16), "dtype float16 is not a depth image"),
    (np.ones((48, 64, 3), np.float32), "must be 2-D"),
])
def test_bad_depth_images_are_refused_naming_the_problem(image, message):
    with pytest.raises(ValueError, match=message):
        check_depth_image(image, SMALL, name="frame 3")


def test_depth_frame_refuses_an_integer_image_without_its_scale():
    with pytest.raises(ValueError, match="from_image"):
        DepthFrame(np.ones((48, 64), np.uint16), SMALL, View("a", [0, 0, 1], [1, 0, 0, 0]))


@pytest.mark.parametrize("orientation, message", [
    ([0, 0, 0, 0], "zero quaternion"),
    ([0, 0, 0, 2], "norm is 2"),
    ([0, 0, 0, 1.01], "norm is 1.01"),
    ([0, 0, np.nan, 1], "NaN or Inf"),
    ([0, 0, 1], "orientation 4"),
])
def test_bad_quaternions_are_refused(orientation, message):
    with pytest.raises(ValueError, match=message):
        frame_pose([0, 0, 0], orientation, name="frame 2")


def test_a_quaternion_within_float_noise_is_normalised():
    view = frame_pose([0, 0, 0], [0, 0, 0, 1.0005])
    np.testing.assert_allclose(view.orientation, [0, 0, 0, 1])


def test_pose_from_matrix_refuses_a_non_rigid_transform():
    m = np.eye(4)
    m[0, 0] = 2.0
    with pytest.raises(ValueError, match="not orthonormal"):
        pose_from_matrix(m)
    m = np.eye(4)
    m[3, 0] = 1.0
    with pytest.raises(ValueError, match="last row"):
        pose_from_matrix(m)


def test_png_and_npy_round_trip():
    rng = np.random.default_rng(4)
    depth = rng.uniform(0.2, 3.0, size=(48, 64)).astype(np.float32)
    depth[5, 5] = 0.0
    png = decode_depth(encode_depth(depth, "png", depth_scale=0.0001), "png")
    assert png.dtype == np.uint16
    np.testing.assert_allclose(png * 0.0001, depth, atol=0.00005 + 1e-7)
    npy = decode_depth(encode_depth(depth, "npy"), "npy")
    np.testing.assert_array_equal(npy, depth)


@pytest.mark.parametrize("data, encoding, message", [
    (b"", "png", "empty"),
    (b"not an image at all", "png", "not a PNG"),
    (b"\x93NUMPY garbage", "npy", "not a .npy array"),
    (b"abc", "jpeg", "encoding must be one of"),
])
def test_undecodable_bytes_are_refused_in_own_words(data, encoding, message):
    with pytest.raises(ValueError, match=message) as info:
        decode_depth(data, encoding)
    assert "allow_pickle" not in str(info.value)


def test_an_object_npy_is_refused_without_unpickling():
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="not a .npy array") as info:
        decode_depth(buf.getvalue(), "npy")
    assert "allow_pickle" not in str(info.value)


def test_an_8_bit_png_is_not_a_depth_image():
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(buf, format="PNG")
    with pytest.raises(ValueError, match="16-bit grayscale"):
        decode_depth(buf.getvalue(), "png")


def test_camera_from_info():
    camera = camera_from_info(width=640, height=480, K=[600, 0, 320, 0, 601, 240, 0, 0, 1], D=[0.1, -0.02, 0, 0],
                              max_range=3.0)
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (600, 601, 320, 240)
    assert camera.distortion == (0.1, -0.02, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="no skew"):
        camera_from_info(width=640, height=480, K=[600, 1, 320, 0, 601, 240, 0, 0, 1])
    with pytest.raises(ValueError, match="9 finite numbers"):
        camera_from_info(width=640, height=480, K=[600, 0, 320])
    with pytest.raises(ValueError, match="distortion_model 'equidistant'"):
        camera_from_info(width=640, height=480, K=[600, 0, 320, 0, 601, 240, 0, 0, 1], distortion_model="equidistant")
