"""A scan's wire inputs -> the library's frames and fusion config (tpvp.scan_inputs), each refusal
with its code; the binary PLY mesh writer read back by open3d."""

from __future__ import annotations

import io

import numpy as np
import pytest

from tpvp.data.readers import encode_mesh
from tpvp.errors import InputError
from tpvp.scan_inputs import (check_frame_sees, check_frames_see, depth_image, frame_extent, frame_record,
                              fusion_config, fusion_plant_scale, fusion_summary, plant_region,
                              scan_camera, scan_frame, stored_frames)

CAMERA = {"width": 8, "height": 6, "fx": 8.0, "fy": 8.0, "cx": 3.5, "cy": 2.5, "min_range": 0.1, "max_range": 2.0}
POSE = {"position": [0.0, 0.0, 1.0], "orientation": [1.0, 0.0, 0.0, 0.0]}  # looking down -z


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def code_of(fn, *args, **kwargs) -> str:
    with pytest.raises(InputError) as info:
        fn(*args, **kwargs)
    return info.value.code


def test_the_three_camera_forms_give_the_same_camera():
    info = {"width": 8, "height": 6, "K": [8.0, 0, 3.5, 0, 8.0, 2.5, 0, 0, 1], "min_range": 0.1, "max_range": 2.0}
    assert scan_camera(info) == scan_camera(CAMERA) == scan_camera(scan_camera(CAMERA))
    assert scan_camera(None) == scan_camera("paper")
    assert code_of(scan_camera, "kinect_v9") == "unknown_camera_preset"
    assert code_of(scan_camera, {**info, "K": [8.0, 1.0, 3.5, 0, 8.0, 2.5, 0, 0, 1]}) == "invalid_camera"
    assert code_of(scan_camera, {**CAMERA, "min_range": 3.0}) == "invalid_camera"
    assert code_of(scan_camera, {**CAMERA, "width": 100}, max_side=64) == "image_too_large"


def test_depth_images_are_refused_from_their_header_with_a_code():
    camera = scan_camera(CAMERA)
    good = np.full((6, 8), 500, np.uint16)
    assert np.array_equal(depth_image(npy(good), "npy"), good)
    assert code_of(depth_image, npy(np.zeros((6, 8), np.float16)), "npy") == "invalid_depth_dtype"
    assert code_of(depth_image, npy(np.zeros((2, 6, 8), np.float32)), "npy") == "invalid_depth"
    assert code_of(depth_image, npy(np.zeros((9000, 2), np.uint16)), "npy") == "image_too_large"
    assert code_of(depth_image, b"\x93NUMPY\x01\x00garbage", "npy") == "invalid_depth"
    assert code_of(depth_image, b"", "png") == "invalid_depth"
    assert code_of(depth_image, npy(good), "jpeg") == "invalid_depth"
    big_endian = scan_frame(good.astype(">u2"), camera, **POSE)  # any byte order of a depth dtype
    assert np.allclose(big_endian.depth, 0.5)


def test_a_frame_is_checked_and_its_record_rebuilds_it_exactly():
    camera = scan_camera(CAMERA)
    image = np.full((6, 8), 500, np.uint16)
    frame = scan_frame(image, camera, depth_scale=0.001, view_id="v1", **POSE)
    assert frame.depth.dtype == np.float32 and np.allclose(frame.depth, 0.5) and frame.view_id == "v1"
    record = frame_record(frame, **POSE)
    assert record["valid_pixels"] == 48 and record["camera"] == camera.to_dict()
    rebuilt = stored_frames([frame.depth], [record])[0]
    assert np.array_equal(rebuilt.points(), frame.points()) and rebuilt.view_id == "v1"
    for bad, code in ((dict(POSE, position=[np.nan, 0, 1]), "invalid_position"),
                      (dict(POSE, orientation=[0, 0, 0, 0]), "invalid_orientation"),
                      (dict(POSE, orientation=[0, 0, 0, 1.01]), "invalid_orientation")):
        assert code_of(scan_frame, image, camera, name="frames[3]", **bad) == code
    assert code_of(scan_frame, image[:5], camera, **POSE) == "depth_size_mismatch"
    assert code_of(scan_frame, image.astype(np.int8), camera, **POSE) == "invalid_depth_dtype"
    assert code_of(scan_frame, np.zeros_like(image), camera, **POSE) == "empty_depth"
    assert code_of(scan_frame, np.full((6, 8), 9000, np.uint16), camera, **POSE) == "empty_depth"  # beyond range
    with pytest.raises(InputError, match=r"^frames\[3\]\.orientation"):
        scan_frame(image, camera, name="frames[3]", **dict(POSE, orientation=[0, 0, 0, 2]))


def test_fusion_overrides_are_validated_and_bounded():
    assert fusion_config(None) == fusion_config({})
    assert fusion_config({"voxel_size": 0.001}).voxel_size == 0.001
    for overrides, where in (({"voxel_size": -1}, "fusion.voxel_size"), ({"nope": 1}, "fusion.nope is not"),
                             ({"voxel_size": 1e-5}, "fusion.voxel_size=1e-05 is out of bounds"),
                             ({"icp_points": 10 ** 6}, "fusion.icp_points"), ({"plant_scale": 1e-3}, "fusion.plant_scale")):
        with pytest.raises(InputError, match=f"^{where}"):
            fusion_config(overrides)
    prior = np.array([[0.0, 0, 0], [0.24, 0, 0]])
    assert fusion_plant_scale(fusion_config({}), prior) == pytest.approx(1.0)
    assert fusion_plant_scale(fusion_config({}), None) is None
    assert fusion_plant_scale(fusion_config({"plant_scale": 2.0}), prior) is None  # the override's own


def test_a_fusion_summary_has_no_nan():
    class Model:
        def summary(self):
            return {"frames": [{"fitness": float("nan"), "points": 3}], "thickness_mm": 0.1}

    assert fusion_summary(Model()) == {"frames": [{"fitness": None, "points": 3}], "thickness_mm": 0.1}


def test_the_mesh_is_a_binary_ply_open3d_reads_back(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(5)
    vertices = rng.random((50, 3))
    triangles = rng.integers(0, 50, size=(80, 3))
    data = encode_mesh(vertices, triangles)
    assert data.startswith(b"ply\nformat binary_little_endian 1.0\nelement vertex 50\n")
    (tmp_path / "m.ply").write_bytes(data)
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "m.ply"))
    assert np.array_equal(np.asarray(mesh.triangles), triangles)
    assert np.array_equal(np.asarray(mesh.vertices), vertices.astype(np.float32).astype(np.float64))
    empty = encode_mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    assert b"element vertex 0\n" in empty and b"element face 0\n" in empty
    with pytest.raises(ValueError, match="outside"):
        encode_mesh(vertices, triangles + 50)


# -- does a frame see the plant? ------------------------------------------------------------

WIDE = {"width": 100, "height": 100, "fx": 100.0, "fy": 100.0, "cx": 49.5, "cy": 49.5, "min_range": 0.1,
        "max_range": 5.0}
LOOKING_UP = {"position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]}  # optical z = world +z
# a plant's box 0.2 m wide 1 m above the camera: its region is grown by 0.1 m to [-0.2, 0.2]^2 x [0.8, 1.2]
PLANT = np.array([[-0.1, -0.1, 0.9], [0.1, 0.1, 1.1]])


def frame_on_plant(pixels: int):
    """A 100 x 100 frame (every pixel sampled) of a wall at 3 m with ``pixels`` of a 10 x 10 block at
    the image centre at 1 m, inside the plant's region."""
    depth = np.full((100, 100), 3.0, np.float32)
    block = np.zeros(100, bool)
    block[:pixels] = True
    depth[45:55, 45:55][block.reshape(10, 10)] = 1.0
    return scan_frame(depth, scan_camera(WIDE), **LOOKING_UP)


def test_the_plant_region_is_the_reference_box_grown_by_half_its_size_and_at_least_5_cm():
    lower, upper = plant_region(PLANT)
    np.testing.assert_allclose(lower, [-0.2, -0.2, 0.8])
    np.testing.assert_allclose(upper, [0.2, 0.2, 1.2])
    lower, upper = plant_region([[0.0, 0.0, 0.0], [0.02, 0.01, 0.0]])  # a seedling: the 5 cm floor
    np.testing.assert_allclose(lower, [-0.05, -0.05, -0.05])
    np.testing.assert_allclose(upper, [0.07, 0.06, 0.05])


def test_a_frame_with_fewer_than_1_percent_of_its_points_in_the_plant_region_is_refused():
    check_frame_sees(frame_on_plant(100), PLANT)  # 100 of 10 000 pixels: 1 %, accepted
    with pytest.raises(InputError, match=r"^frames\[2\]: the frame does not look at the plant") as info:
        check_frame_sees(frame_on_plant(99), PLANT, name="frames[2]")
    err = info.value
    assert err.code == "frame_misses_plant" and "optical frame (z forward" in str(err)
    assert err.details["inside_fraction"] == pytest.approx(0.0099)
    # the centroid: (0.99 % at 1 m, the rest at 3 m) on the axis, 1.2 m the region's top
    assert err.details["centroid_distance"] == pytest.approx(0.0099 * 1.0 + 0.9901 * 3.0 - 1.2, abs=1e-6)
    assert err.details["nearest_distance"] == pytest.approx(0.0, abs=1e-12)
    assert err.details["region"] == {"min": pytest.approx([-0.2, -0.2, 0.8]), "max": pytest.approx([0.2, 0.2, 1.2])}


def test_a_frame_looking_away_or_posed_by_the_camera_body_frame_is_refused():
    from tpvp.viewspace import look_at, matrix_to_quaternion, quaternion_to_matrix

    camera = scan_camera(WIDE)
    depth = np.full((100, 100), 1.4, np.float32)  # a surface 1.4 m along the optical axis
    position = np.array([0.0, 0.0, -0.5])  # half a metre below the plant, looking up at it
    towards = look_at(position, np.array([0.0, 0.0, 1.0]))
    away = look_at(position, np.array([0.0, 0.0, -2.0]))
    # the camera body's axes (x forward, y left, z up) sent for the optical frame's
    body_to_optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axes in body axes
    body = matrix_to_quaternion(quaternion_to_matrix(towards) @ body_to_optical.T)
    check_frame_sees(scan_frame(depth, camera, position=position, orientation=towards), PLANT)
    for orientation in (away, body):
        frame = scan_frame(depth, camera, position=position, orientation=orientation)
        assert code_of(check_frame_sees, frame, PLANT) == "frame_misses_plant"


def test_frames_are_checked_against_the_prior_else_the_scans_earlier_frames():
    good, wall = frame_on_plant(100), frame_on_plant(0)
    check_frames_see([wall], ["frame"])  # a scan's first frame without a prior: nothing to compare with
    with pytest.raises(InputError, match=r"^frames\[1\]") as info:
        check_frames_see([good, wall], ["frames[0]", "frames[1]"], prior_points=PLANT)
    assert info.value.code == "frame_misses_plant" and "the plant's prior" in str(info.value)
    # no prior: a frame's own extent is the reference of the ones after it, stored or in the request
    at_1m = scan_frame(np.full((100, 100), 1.0, np.float32), scan_camera(WIDE), **LOOKING_UP)
    record = frame_record(at_1m, **LOOKING_UP)
    np.testing.assert_allclose(record["extent"], frame_extent(at_1m))
    assert np.asarray(record["extent"])[:, 2] == pytest.approx([1.0, 1.0])
    far = scan_frame(np.full((100, 100), 3.0, np.float32), scan_camera(WIDE), **LOOKING_UP)
    with pytest.raises(InputError, match=r"^frames\[0\].*the scan's earlier frames"):
        check_frames_see([far], ["frames[0]"], records=[record])
    with pytest.raises(InputError, match=r"^frames\[1\]"):
        check_frames_see([at_1m, far], ["frames[0]", "frames[1]"])
    check_frames_see([far], ["frame"], records=[{"view_id": None}])  # a record without an extent: no reference
