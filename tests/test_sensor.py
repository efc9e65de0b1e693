"""The realistic depth sensor of the simulator (tpvp.sim.sensor) against analytic depths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tpvp.frames import pixel_rays
from tpvp.sim.camera import Camera
from tpvp.sim.sensor import (DepthNoise, DepthSensor, FlyingPixels, PoseError, PoseErrorModel, realistic_noise,
                             rotation_vector_matrix)
from tpvp.viewspace import View, look_at

CAMERA = Camera(width=160, height=120, fx=120.0, fy=121.0, cx=79.5, cy=59.5, max_range=3.0)
DISTORTED = Camera(width=160, height=120, fx=120.0, fy=121.0, cx=80.0, cy=61.0, max_range=3.0,
                   distortion=(-0.15, 0.03, 0.0005, -0.0008, 0.0))
DOWN = View("down", [0.0, 0.0, 1.0], look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]))


def plane_mesh(z: float = 0.0, half: float = 2.0):
    vertices = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return vertices, np.array([[0, 1, 2], [0, 2, 3]])


def box_mesh(low, high):
    x0, y0, z0 = low
    x1, y1, z1 = high
    v = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], dtype=np.float64)
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return v, np.array(faces)


@pytest.mark.parametrize("camera", [CAMERA, DISTORTED])
def test_a_plane_renders_its_analytic_depth(camera):
    view = View("tilted", [0.1, -0.05, 0.8], look_at([0.1, -0.05, 0.8], [0.3, 0.2, 0.0]))
    depth, plant = DepthSensor(mesh=plane_mesh(0.0), camera=camera).render(view)
    # the ray of each pixel (x, y, 1) in the optical frame meets z = 0 at depth t
    rays = pixel_rays(camera).astype(np.float64) @ view.rotation.T
    t = -view.position[2] / rays[..., 2]
    expected = np.where((t > 0) & (t * np.linalg.norm(pixel_rays(camera), axis=-1) <= camera.max_range), t, 0.0)
    assert plant.sum() > 0.9 * camera.width * camera.height
    np.testing.assert_allclose(depth, expected, atol=2e-6)


def test_a_cube_renders_its_analytic_depth_and_background_is_empty():
    low, high = (-0.05, -0.04, 0.0), (0.05, 0.06, 0.1)
    depth, plant = DepthSensor(mesh=box_mesh(low, high), camera=CAMERA).render(DOWN)
    rays = pixel_rays(CAMERA).astype(np.float64)
    # looking straight down from z = 1: the top face z = 0.1 at depth 0.9 where the ray falls inside it
    world = rays @ DOWN.rotation.T * 0.9 + DOWN.position
    inside = (world[..., 0] > low[0]) & (world[..., 0] < high[0]) & (world[..., 1] > low[1]) & (world[..., 1] < high[1])
    # pixels next to the face's border are neither certainly in nor out
    margin = (np.abs(world[..., 0] - low[0]) > 0.002) & (np.abs(world[..., 0] - high[0]) > 0.002) & \
             (np.abs(world[..., 1] - low[1]) > 0.002) & (np.abs(world[..., 1] - high[1]) > 0.002)
    np.testing.assert_allclose(depth[inside & margin], 0.9, atol=1e-6)
    assert (depth[~inside & margin] == 0).all() and (plant == (depth > 0)).all()


def test_splats_of_a_sampled_plane_render_the_plane():
    g = np.arange(-0.1, 0.1, 0.0004)
    x, y = np.meshgrid(g, g)
    points = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 0.02)])
    depth, _ = DepthSensor(points, camera=CAMERA, splat_size=0.0005).render(DOWN)
    rays = pixel_rays(CAMERA).astype(np.float64) @ DOWN.rotation.T
    world = rays * 0.98 + DOWN.position
    inner = (np.abs(world[..., 0]) < 0.09) & (np.abs(world[..., 1]) < 0.09)
    np.testing.assert_allclose(depth[inner], 0.98, atol=1e-6)


@pytest.mark.parametrize("distance", [0.3, 0.6, 1.2])
def test_stereo_noise_has_the_d435_sigma(distance):
    noise = realistic_noise("realsense_d435")
    sensor = DepthSensor(mesh=plane_mesh(0.0, half=5.0), camera=CAMERA, noise=noise, seed=3)
    view = View("v", [0.0, 0.0, distance], look_at([0.0, 0.0, distance], [0.0, 0.0, 0.0]))
    clean, _ = sensor.render(view)
    frames = [sensor.capture(view).depth - clean for _ in range(5)]
    error = np.concatenate([f[clean > 0] for f in frames]).astype(np.float64)
    expected = distance ** 2 * 0.08 / (CAMERA.fx * 0.05)
    # 96k samples: the standard deviation's sampling error is about 0.25 %
    assert abs(error.std() / expected - 1.0) < 0.02
    assert abs(error.mean()) < 4 * expected / math.sqrt(len(error))


def test_constant_noise_and_none():
    assert DepthNoise().sigma(np.array([1.0]), 100.0)[0] == 0.0
    assert DepthNoise("constant", std=0.002).sigma(np.array([0.1, 3.0]), 100.0).tolist() == [0.002, 0.002]
    with pytest.raises(ValueError, match="noise kind"):
        DepthNoise("gaussian")
    with pytest.raises(ValueError, match="no realistic sensor model for camera 'azure_kinect_nfov'"):
        realistic_noise("azure_kinect_nfov")


def test_flying_pixels_only_at_discontinuities_and_within_the_gap():
    # a small square 0.3 m in front of a far wall: its border is a discontinuity
    square = box_mesh((-0.05, -0.05, 0.29), (0.05, 0.05, 0.3))
    wall = plane_mesh(0.0, half=5.0)
    vertices = np.vstack([square[0], wall[0]])
    triangles = np.vstack([square[1], wall[1] + len(square[0])])
    flying = FlyingPixels(fraction=0.02, max_push=0.02, jump=0.005)
    sensor = DepthSensor(mesh=(vertices, triangles), camera=CAMERA, flying=flying, seed=5)
    clean, _ = sensor.render(DOWN)
    noisy = sensor.capture(DOWN).depth
    moved = noisy != clean
    assert moved.sum() == round(0.02 * (clean > 0).sum())
    padded = np.pad(clean, 1, constant_values=np.inf)
    neighbours = np.stack([padded[1:-1, :-2], padded[1:-1, 2:], padded[:-2, 1:-1], padded[2:, 1:-1]])
    gap = np.where(neighbours - clean > 0.005, neighbours - clean, 0.0).max(axis=0)
    assert (gap[moved] > 0).all()  # every flying pixel sits at a discontinuity
    push = (noisy - clean)[moved]
    assert (push >= 0).all() and (push <= np.minimum(gap[moved], 0.02) + 1e-6).all()
    assert push.max() > 0.015  # pushed up to the cap, not only by a little


def test_dropout_and_the_table_pixels_are_cleared():
    square = box_mesh((-0.05, -0.05, 0.0), (0.05, 0.05, 0.05))
    table = plane_mesh(-0.001, half=0.5)
    sensor = DepthSensor(mesh=square, camera=CAMERA, occluders=np.asarray(table[0])[table[1]], dropout=0.3, seed=2)
    frame = sensor.capture(DOWN)
    clean, plant = sensor.render(DOWN)
    assert (frame.depth[~plant] == 0).all()  # the table is never reported
    lost = 1.0 - (frame.depth > 0).sum() / plant.sum()
    assert abs(lost - 0.3) < 0.03


def test_a_view_that_sees_nothing_is_refused():
    sensor = DepthSensor(mesh=box_mesh((-0.05, -0.05, 0.0), (0.05, 0.05, 0.05)), camera=CAMERA)
    away = View("away", [0.0, 0.0, 1.0], look_at([0.0, 0.0, 1.0], [0.0, 0.0, 2.0]))
    with pytest.raises(ValueError, match="sees no part of the plant"):
        sensor.capture(away)


def test_pose_error_magnitudes():
    rng = np.random.default_rng(0)
    error = PoseError(0.003, 1.0)
    motions = [error.random(rng) for _ in range(4000)]
    t = np.array([np.linalg.norm(m[:3, 3]) for m in motions])
    angle = np.degrees([math.acos(np.clip((np.trace(m[:3, :3]) - 1) / 2, -1, 1)) for m in motions])
    assert abs(math.sqrt(np.mean(t ** 2)) / 0.003 - 1) < 0.05
    assert abs(math.sqrt(np.mean(angle ** 2)) - 1.0) < 0.05
    fixed = error.fixed(rng)
    assert abs(np.linalg.norm(fixed[:3, 3]) - 0.003) < 1e-12
    assert abs(math.degrees(math.acos((np.trace(fixed[:3, :3]) - 1) / 2)) - 1.0) < 1e-9
    assert PoseError.parse("1,0.25") == PoseError(0.001, 0.25)
    with pytest.raises(ValueError, match="MM,DEG"):
        PoseError.parse("1")
    with pytest.raises(ValueError, match=">= 0"):
        PoseError(-1.0, 0.0)


def test_hand_eye_offset_is_fixed_and_per_capture_error_is_fresh():
    model = PoseErrorModel(PoseError(0.0, 0.0), PoseError(0.002, 0.5), seed=9)
    a, b = model.believed(DOWN), model.believed(DOWN)
    np.testing.assert_allclose(a.position, b.position)
    assert abs(np.linalg.norm(a.position - DOWN.position) - 0.002) < 1e-12
    same = PoseErrorModel(PoseError(0.0, 0.0), PoseError(0.002, 0.5), seed=9).believed(DOWN)
    np.testing.assert_array_equal(same.position, a.position)
    noisy = PoseErrorModel(PoseError(0.001, 0.25), PoseError(), seed=1)
    assert not np.allclose(noisy.believed(DOWN).position, noisy.believed(DOWN).position)
    assert PoseErrorModel().believed(DOWN) is DOWN


def test_rotation_vector_matrix_is_rodrigues():
    r = rotation_vector_matrix(np.array([0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rotation_vector_matrix(np.zeros(3)), np.eye(3))


def test_capture_is_seeded():
    sensor_a = DepthSensor(mesh=plane_mesh(0.0), camera=CAMERA, noise=realistic_noise("paper"), seed=4)
    sensor_b = DepthSensor(mesh=plane_mesh(0.0), camera=CAMERA, noise=realistic_noise("paper"), seed=4)
    np.testing.assert_array_equal(sensor_a.capture(DOWN).depth, sensor_b.capture(DOWN).depth)
