"""One surface from depth frames (tpvp.fusion) against analytic scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tpvp.frames import DepthFrame
from tpvp.fusion import FusionConfig, fuse_frames
from tpvp.sim.camera import Camera
from tpvp.sim.sensor import DepthNoise, DepthSensor, FlyingPixels, rotation_vector_matrix
from tpvp.viewspace import View, look_at, matrix_to_quaternion

CAMERA = Camera(width=320, height=240, fx=240.0, fy=241.0, cx=159.5, cy=119.5, max_range=2.0)
DISTORTED = Camera(width=320, height=240, fx=240.0, fy=241.0, cx=161.0, cy=118.0, max_range=2.0,
                   distortion=(-0.12, 0.02, 0.0004, -0.0006, 0.0))


def sphere_mesh(centre, radius, n=64):
    theta = np.linspace(0, math.pi, n)
    phi = np.linspace(0, 2 * math.pi, 2 * n, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = np.column_stack([np.sin(t).ravel() * np.cos(p).ravel(), np.sin(t).ravel() * np.sin(p).ravel(),
                         np.cos(t).ravel()]) * radius + centre
    rows, cols = n, 2 * n
    faces = []
    for i in range(rows - 1):
        for j in range(cols):
            a, b = i * cols + j, i * cols + (j + 1) % cols
            c, d = (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols
            faces += [[a, c, b], [b, c, d]]
    return v, np.array(faces)


def box_mesh(low, high, rotation=np.eye(3)):
    v = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
    centre = v.mean(axis=0)
    v = (v - centre) @ rotation.T + centre
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return v, np.array(faces)


def merge(*meshes):
    vertices, triangles, base = [], [], 0
    for v, t in meshes:
        vertices.append(v)
        triangles.append(t + base)
        base += len(v)
    return np.vstack(vertices), np.vstack(triangles)


def ring_views(n, radius=0.4, height=0.2, target=(0.0, 0.0, 0.03)):
    views = []
    for i in range(n):
        a = 2 * math.pi * i / n
        p = np.array([radius * math.cos(a), radius * math.sin(a), height + 0.1 * (i % 2)])
        views.append(View(str(i), p, look_at(p, target)))
    return views


def distance_to_sphere(points, centre, radius):
    return np.abs(np.linalg.norm(points - centre, axis=1) - radius)


def test_noise_free_frames_reproduce_the_surface_within_half_a_voxel():
    centre, radius = np.array([0.0, 0.0, 0.05]), 0.05
    sensor = DepthSensor(mesh=sphere_mesh(centre, radius), camera=CAMERA)
    frames = [sensor.capture(v) for v in ring_views(8)]
    config = FusionConfig(refine_poses=False, depth_subpixel=0.0)
    fused = fuse_frames(frames, config, plant_scale=1.0)
    voxel = config.voxel_size
    assert distance_to_sphere(fused.points, centre, radius).max() <= voxel / 2
    # the mesh is the projective field's zero crossing: off by up to about half a pixel's
    # footprint on tilted surfaces (1.7 mm pixels at 0.4 m here), within a voxel on average
    footprint = 0.45 / CAMERA.fx
    mesh = distance_to_sphere(fused.vertices, centre, radius)
    assert mesh.mean() <= voxel and mesh.max() <= 1.5 * footprint
    # complete: every part of the sphere a view saw at less than 53 degrees' incidence (steeper
    # pixels are dropped as discontinuities) has a fused point within two cells
    from tpvp.neighbours import Neighbours

    seen = []
    for f in frames:
        p = f.points()
        ray = p - f.pose.position
        cos = np.einsum("ij,ij->i", -ray / np.linalg.norm(ray, axis=1, keepdims=True),
                        (p - centre) / np.linalg.norm(p - centre, axis=1, keepdims=True))
        seen.append(p[cos > 0.6])
    gap, _ = Neighbours(fused.points).query(np.vstack(seen))
    assert gap.max() <= 2 * config.output_voxel
    # one point per occupied output cell, on the surface, not a thick band
    keys = np.floor(fused.points / config.output_voxel).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(fused.points)
    assert fused.thickness < voxel / 4


def test_a_distorted_camera_is_undistorted_before_integration():
    centre, radius = np.array([0.0, 0.0, 0.05]), 0.05
    sensor = DepthSensor(mesh=sphere_mesh(centre, radius), camera=DISTORTED)
    frames = [sensor.capture(v) for v in ring_views(6)]
    fused = fuse_frames(frames, FusionConfig(refine_poses=False, depth_subpixel=0.0), plant_scale=1.0)
    # nearest-pixel resampling of a distorted image: within one voxel
    assert distance_to_sphere(fused.points, centre, radius).max() <= FusionConfig().voxel_size


def _scene():
    rot = rotation_vector_matrix(np.array([0.2, -0.3, 0.5]))
    return merge(box_mesh((-0.08, -0.06, 0.0), (0.02, 0.04, 0.06)),
                 box_mesh((0.03, -0.02, 0.0), (0.09, 0.07, 0.12), rot),
                 box_mesh((-0.05, 0.05, 0.02), (0.0, 0.09, 0.05), rot.T),
                 sphere_mesh(np.array([0.0, -0.08, 0.04]), 0.03, n=24))


def _perturbed(view: View, motion: np.ndarray) -> View:
    m = motion @ view.matrix
    return View(view.id, m[:3, 3], matrix_to_quaternion(m[:3, :3]))


def _world_motion(rotvec, shift, centre):
    m = np.eye(4)
    m[:3, :3] = rotation_vector_matrix(np.asarray(rotvec))
    m[:3, 3] = centre + np.asarray(shift) - m[:3, :3] @ centre
    return m


def _error(refined: View, truth: View, centre: np.ndarray) -> tuple[float, float]:
    """What the refined pose does wrong to the scene: displacement of its centre (m) and angle (deg)."""
    d = refined.matrix @ np.linalg.inv(truth.matrix)
    shift = float(np.linalg.norm(d[:3, :3] @ centre + d[:3, 3] - centre))
    angle = math.degrees(math.acos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    return shift, angle


def _camera_error(view: View, rotvec, shift) -> View:
    """``view`` as a robot reports it when its camera is off by a small motion in its own frame."""
    e = np.eye(4)
    e[:3, :3] = rotation_vector_matrix(np.asarray(rotvec))
    e[:3, 3] = shift
    m = view.matrix @ e
    return View(view.id, m[:3, 3], matrix_to_quaternion(m[:3, :3]))


def _common_motion(refined: list[View], truth: list[View], centre: np.ndarray) -> np.ndarray:
    """The one rigid motion G (world) that best maps the refined poses onto the true ones."""
    rotations = [t.rotation @ r.rotation.T for r, t in zip(refined, truth)]
    u, _, vt = np.linalg.svd(np.sum(rotations, axis=0))
    rot = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    g = np.eye(4)
    g[:3, :3] = rot
    g[:3, 3] = np.mean([t.position - rot @ r.position for r, t in zip(refined, truth)], axis=0)
    return g


def test_pose_refinement_recovers_a_known_perturbation():
    """Two frames' cameras off by 3 mm and 1 degree: every refined pose relative to the others
    within 0.2 mm and 0.05 degrees of the truth (the frames alone cannot tell one rigid motion
    of them all, which the pose prior keeps small: a fraction of the perturbation)."""
    centre = np.array([0.0, 0.0, 0.05])
    sensor = DepthSensor(mesh=_scene(), camera=CAMERA)
    views = ring_views(8, target=centre)
    rotvec = np.radians(1.0) * np.array([0.6, -0.48, 0.64])
    shift = np.array([0.002, -0.0015, 0.0015])
    reported = {2: _camera_error(views[2], rotvec, shift), 5: _camera_error(views[5], -rotvec, -shift)}
    frames = [sensor.capture(v, reported=reported.get(i)) for i, v in enumerate(views)]
    fused = fuse_frames(frames, FusionConfig(depth_subpixel=0.0), plant_scale=1.0)
    refined = [f.pose for f in fused.frames]
    g = _common_motion(refined, views, centre)
    common = _error(View("g", g[:3, 3], matrix_to_quaternion(g[:3, :3])), View("i", [0, 0, 0], [0, 0, 0, 1]), centre)
    assert common[0] < 0.001 and common[1] < 0.25
    for view, result in zip(views, fused.frames):
        m = g @ result.pose.matrix
        shift_err, angle = _error(View(view.id, m[:3, 3], matrix_to_quaternion(m[:3, :3])), view, centre)
        assert result.refined
        assert shift_err < 0.0002 and angle < 0.05, (view.id, shift_err, angle)
    corrected = {f.index: f.rotation_deg for f in fused.frames}
    assert corrected[2] > 0.7 and corrected[5] > 0.7  # the perturbed frames were the ones turned
    assert max(v for k, v in corrected.items() if k not in (2, 5)) < 0.3


def test_without_refinement_the_perturbation_stays_as_thickness():
    centre = np.array([0.0, 0.0, 0.05])
    sensor = DepthSensor(mesh=_scene(), camera=CAMERA)
    views = ring_views(8, target=centre)
    motion = _world_motion(np.radians(1.0) * np.array([0.6, -0.48, 0.64]), [0.002, -0.0015, 0.0015], centre)
    frames = [sensor.capture(v, reported=_perturbed(v, motion) if i % 2 else None) for i, v in enumerate(views)]
    plain = fuse_frames(frames, FusionConfig(depth_subpixel=0.0, refine_poses=False), plant_scale=1.0)
    refined = fuse_frames(frames, FusionConfig(depth_subpixel=0.0), plant_scale=1.0)
    assert plain.thickness > 3 * refined.thickness
    assert all(not f.refined and f.translation_mm == 0 for f in plain.frames)


def test_a_correction_that_fits_too_few_points_is_refused_and_flagged():
    centre = np.array([0.0, 0.0, 0.05])
    sensor = DepthSensor(mesh=_scene(), camera=CAMERA)
    views = ring_views(6, target=centre)
    far = _world_motion([0.0, 0.0, 0.0], [0.0, 0.0, 0.004], centre)
    frames = [sensor.capture(v, reported=_perturbed(v, far) if i == 3 else None) for i, v in enumerate(views)]
    config = FusionConfig(depth_subpixel=0.0, min_fitness=0.99)  # no frame overlaps the others that much
    fused = fuse_frames(frames, config, plant_scale=1.0)
    refused = fused.frames[3]
    assert not refused.refined and refused.translation_mm == 0.0 and refused.fitness < 0.99
    np.testing.assert_allclose(refused.pose.position, frames[3].pose.position)
    assert "pose_refinement_refused" in fused.flags


def test_a_correction_beyond_the_plausible_pose_error_is_implausible():
    from tpvp.fusion import _plausible_pose

    config = FusionConfig()  # 20 mm x s, at least 5 mm (a robot's error), and 5 degrees
    reported = np.eye(4)
    moved = np.eye(4)
    moved[:3, 3] = [0.0, 0.015, 0.0]
    assert _plausible_pose(reported, moved, config, 1.0)
    assert not _plausible_pose(reported, moved, config, 0.5)  # 10 mm at half the scale
    moved[:3, 3] = [0.0, 0.0045, 0.0]
    assert _plausible_pose(reported, moved, config, 0.05)  # a seedling's 1 mm bound is raised to 5 mm
    moved[:3, 3] = [0.0, 0.0055, 0.0]
    assert not _plausible_pose(reported, moved, config, 0.05)
    turned = np.eye(4)
    turned[:3, :3] = rotation_vector_matrix(np.radians([0.0, 6.0, 0.0]))
    assert not _plausible_pose(reported, turned, config, 1.0)


def test_flying_pixels_and_noise_leave_no_ghosts():
    centre, radius = np.array([0.0, 0.0, 0.05]), 0.05
    noise = DepthNoise("stereo", baseline=0.05, subpixel=0.08)
    sensor = DepthSensor(mesh=sphere_mesh(centre, radius), camera=CAMERA, noise=noise,
                         flying=FlyingPixels(fraction=0.02), seed=8)
    frames = [sensor.capture(v) for v in ring_views(8)]
    union = np.vstack([f.points() for f in frames])
    fused = fuse_frames(frames, FusionConfig(), plant_scale=1.0)
    sigma = 0.4 ** 2 * 0.08 / (CAMERA.fx * 0.05)  # about 1 mm at 0.4 m for this 240 px focal length
    assert (distance_to_sphere(union, centre, radius) > 0.002).sum() > 100  # the flying pixels
    d = distance_to_sphere(fused.points, centre, radius)
    assert np.percentile(d, 99) < 2.5 * sigma and d.max() < 4 * sigma and d.mean() < 0.7 * sigma


def test_summary_and_bad_input():
    sensor = DepthSensor(mesh=sphere_mesh(np.array([0.0, 0.0, 0.05]), 0.05), camera=CAMERA)
    frames = [sensor.capture(v) for v in ring_views(3)]
    fused = fuse_frames(frames, plant_scale=1.0)
    s = fused.summary()
    assert s["points"] == len(fused.points) and len(s["frames"]) == 3
    assert set(s["pose_correction_mm"]) == {"mean", "max"} and s["thickness_mm"] >= 0
    with pytest.raises(ValueError, match="at least one frame"):
        fuse_frames([])
    with pytest.raises(ValueError, match=r"frames\[1\] is a ndarray, not a DepthFrame"):
        fuse_frames([frames[0], np.zeros((240, 320))])
    with pytest.raises(ValueError):
        FusionConfig(voxel_size=-1)


def test_auto_plant_scale_is_not_inflated_by_flying_pixels():
    mesh = sphere_mesh(np.array([0.0, 0.0, 0.05]), 0.05)
    views = ring_views(8)
    from tpvp.scale import plant_radius

    clean = [DepthSensor(mesh=mesh, camera=CAMERA).capture(v) for v in views]
    true_scale = plant_radius(np.vstack([f.points() for f in clean])) / 0.12
    flying = [DepthSensor(mesh=mesh, camera=CAMERA, flying=FlyingPixels(fraction=0.05), seed=3).capture(v)
              for v in views]
    raw_scale = plant_radius(np.vstack([f.points() for f in flying])) / 0.12
    fused = fuse_frames(flying, FusionConfig(refine_poses=False))
    assert raw_scale > 1.015 * true_scale  # pushed along their rays past the rim
    # measured on the cleaned frames: the rim, where flying pixels sit, is cut with them
    assert fused.plant_scale == pytest.approx(true_scale, rel=0.04)


def test_a_single_frame_fuses_without_refinement():
    sensor = DepthSensor(mesh=sphere_mesh(np.array([0.0, 0.0, 0.05]), 0.05), camera=CAMERA)
    view = ring_views(1)[0]
    fused = fuse_frames([sensor.capture(view)], plant_scale=1.0)
    assert len(fused.points) > 50 and not fused.frames[0].refined
    assert isinstance(fused.frames[0].pose, View) and fused.frames[0].view_id == "0"
    assert isinstance(DepthFrame, type)


def test_a_plant_a_few_pixels_wide_fuses_to_its_measurements():
    """A seedling of 1 cm at 0.45 m covers a few pixels: its frames keep no normal patch and the
    field no surface; the fused model is then the cell means of what the frames measured (flagged),
    on the seedling, not an error."""
    centre = np.array([0.0, 0.0, 0.03])
    radius = 0.005
    mesh = sphere_mesh(centre, radius, n=16)
    frames = [DepthSensor(mesh=mesh, camera=CAMERA).capture(v) for v in ring_views(4)]
    assert all(0 < f.valid.sum() < 60 for f in frames)
    fused = fuse_frames(frames)
    assert "no_tsdf_surface" in fused.flags and len(fused.points) > 0
    assert distance_to_sphere(fused.points, centre, radius).max() < 0.0005
    assert fused.plant_scale == pytest.approx(radius / 0.12, rel=0.5)


def test_cleaning_keeps_a_leaf_two_pixels_wide_and_cuts_a_wide_one_s_rim():
    """The rim of a silhouette goes where the structure has an inside; a strip one or two pixels
    wide has none and stays whole. Depth jumps go on both sides wherever they are."""
    from tpvp.fusion import _discontinuities

    depth = np.zeros((20, 30), dtype=np.float32)
    depth[2:4, 2:28] = 0.4  # a leaf two pixels wide
    depth[8:16, 4:12] = 0.4  # a wide leaf
    depth[8:16, 16:26] = 0.4  # a wide leaf ...
    depth[11:13, 20:22] = 0.45  # ... with a 50 mm jump inside it
    threshold = np.full(depth.shape, 0.005)
    drop = _discontinuities(depth, threshold)
    assert not drop[2:4, 2:28].any()
    assert drop[8, 4:12].all() and drop[15, 4:12].all() and drop[8:16, 4].all() and drop[8:16, 11].all()
    assert not drop[9:15, 5:11].any()  # the wide leaf's inside
    assert drop[11:13, 20:22].all() and drop[10, 20:22].all() and drop[11:13, 19].all()  # both sides of the jump
    assert not drop[depth == 0].any()
