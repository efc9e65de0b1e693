"""The frames directory: depth within the quantisation of its depth scale, poses and cameras
exactly, and every malformed directory refused with a message naming what is wrong."""

import json

import numpy as np
import pytest

from tpvp.data.frames_dir import MANIFEST, depth_scale_for, read_frames, write_frames
from tpvp.frames import DepthFrame, encode_depth, frame_pose
from tpvp.sim.camera import Camera

CAMERA = Camera(width=64, height=48, fx=60.0, fy=61.0, cx=31.5, cy=23.5, min_range=0.1, max_range=8.0,
                distortion=(0.01, -0.002, 0.0005, -0.0003, 0.0001))
SMALL = Camera(width=32, height=24, fx=30.0, fy=30.0, cx=15.5, cy=11.5, max_range=3.0)


def make_frame(seed: int, camera: Camera = CAMERA, *, deepest: float = 3.0, view_id=None, name="f") -> DepthFrame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, deepest, (camera.height, camera.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    depth[0, 0] = deepest
    q = rng.normal(size=4)
    pose = frame_pose(rng.normal(size=3), q / np.linalg.norm(q), name=name)
    return DepthFrame(depth, camera, pose, view_id)


@pytest.fixture
def frames():
    return [make_frame(1, name="image_0000"), make_frame(2, view_id="v07", name="v07"),
            make_frame(3, SMALL, deepest=9.0, name="far")]


def test_round_trip(tmp_path, frames):
    manifest_path = write_frames(frames, tmp_path / "out")
    assert manifest_path == tmp_path / "out" / MANIFEST
    manifest = json.loads(manifest_path.read_text())
    assert [e["depth_scale"] for e in manifest["frames"]] == [0.0001, 0.0001, 0.001]  # 9 m needs 1 mm units
    assert [e["file"] for e in manifest["frames"]] == ["frame_0000.png", "frame_0001.png", "frame_0002.png"]
    back = read_frames(tmp_path / "out")
    assert len(back) == 3
    for got, want, scale in zip(back, frames, (0.0001, 0.0001, 0.001)):
        assert got.camera == want.camera
        assert got.pose.id == want.pose.id and got.view_id == want.view_id
        np.testing.assert_array_equal(got.pose.position, want.pose.position)
        np.testing.assert_allclose(got.pose.orientation, want.pose.orientation, rtol=0, atol=2e-16)
        assert np.array_equal(got.depth > 0, want.depth > 0)
        error = np.abs(got.depth.astype(np.float64) - want.depth)
        assert error.max() <= scale / 2 + 1e-6
        assert error.max() > scale / 4  # the depth really was quantised at this scale


def test_sub_millimetre_depths_survive(tmp_path):
    frame = make_frame(4)
    depth = np.array(frame.depth)
    depth[depth > 0] = 0.5 + 0.0003 * (np.arange((depth > 0).sum()) % 5)  # steps of 0.3 mm
    write_frames([DepthFrame(depth, CAMERA, frame.pose)], tmp_path / "out")
    back = read_frames(tmp_path / "out")[0].depth
    np.testing.assert_allclose(back, depth, rtol=0, atol=1e-6)


def test_depth_scale_for():
    assert depth_scale_for(np.array([[0.0, 6.5535]])) == 0.0001
    assert depth_scale_for(np.array([[np.nan, 6.5536]])) == 0.001
    assert depth_scale_for(np.array([[65.535]])) == 0.001
    with pytest.raises(ValueError, match=r"far: depth 70.000 m does not fit a 16-bit PNG even at 0.001 m per unit"):
        depth_scale_for(np.array([[70.0]]), name="far")


def test_write_refuses(tmp_path, frames):
    with pytest.raises(ValueError, match="no frames to write"):
        write_frames([], tmp_path / "a")
    with pytest.raises(ValueError, match="frame 1 is a str, not a DepthFrame"):
        write_frames([frames[0], "x"], tmp_path / "a")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "old.png").write_bytes(b"x")
    with pytest.raises(ValueError, match="b: not an empty directory; write the frames to a new one"):
        write_frames(frames, tmp_path / "b")
    deep = make_frame(5, deepest=80.0, name="deep")
    with pytest.raises(ValueError, match="frame 'deep': depth 80.000 m does not fit a 16-bit PNG"):
        write_frames([deep], tmp_path / "c")
    write_frames(frames, tmp_path / "d")  # an empty existing directory is fine
    with pytest.raises(ValueError, match="not an empty directory"):
        write_frames(frames, tmp_path / "d")


@pytest.fixture
def written(tmp_path, frames):
    write_frames(frames, tmp_path / "out")
    return tmp_path / "out"


def edit_manifest(directory, change) -> None:
    path = directory / MANIFEST
    manifest = json.loads(path.read_text())
    change(manifest)
    path.write_text(json.dumps(manifest))


@pytest.mark.parametrize("change, message", [
    (lambda m: m.update(format="other"), "not a tpvp-frames manifest"),
    (lambda m: m.update(version=2), "version 2 is not supported"),
    (lambda m: m.update(frames=[]), "'frames' must be a non-empty list"),
    (lambda m: m["frames"].__setitem__(1, 5), "frame 1 must be an object"),
    (lambda m: m["frames"][0].pop("orientation"), "frame 0 lacks orientation"),
    (lambda m: m["frames"][0].update(file="../frame_0000.png"), "file must be a plain file name in the directory"),
    (lambda m: m["frames"][0].update(id=""), "id must be a non-empty string"),
    (lambda m: m["frames"][2].update(view_id=3), "frame 2: view_id must be a non-empty string or null"),
    (lambda m: m["frames"][0].update(depth_scale=0), "depth_scale must be a positive number"),
    (lambda m: m["frames"][0].update(camera=[1, 2]), "camera must be an object"),
    (lambda m: m["frames"][0]["camera"].pop("fx"), "camera: missing fields \\['fx'\\]"),
    (lambda m: m["frames"][0]["camera"].update(lens="wide"), "camera: unknown fields \\['lens'\\]"),
    (lambda m: m["frames"][0]["camera"].update(fx=-1), "camera.fx must be a positive focal length"),
    (lambda m: m["frames"][1].update(orientation=[0, 0, 0, 2]), "v07: orientation must be a unit quaternion"),
    (lambda m: m["frames"][1].update(position=[0, 0]), "v07: position must have 3 components"),
    (lambda m: m["frames"][0].update(file="frame_0002.png"),
     r"frame 0 \(frame_0002.png\): image_0000: depth image is 32 x 24 pixels but the camera's intrinsics are for 64 x 48"),
])
def test_read_refuses_a_bad_manifest(written, change, message):
    edit_manifest(written, change)
    with pytest.raises(ValueError, match=message):
        read_frames(written)


def test_read_refuses_missing_and_broken_files(tmp_path, written):
    with pytest.raises(ValueError, match="nowhere: no such directory"):
        read_frames(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty: no frames.json; not a frames directory"):
        read_frames(tmp_path / "empty")
    (written / "frame_0001.png").unlink()
    with pytest.raises(ValueError, match="frame 1: its depth image frame_0001.png is missing"):
        read_frames(written)
    (written / "frame_0001.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"frame 1 \(frame_0001.png\): frame_0001.png: the depth bytes are not a PNG"):
        read_frames(written)
    (written / "frame_0001.png").write_bytes(encode_depth(np.zeros((48, 64)), "png"))
    with pytest.raises(ValueError, match="v07: depth image has no valid depth"):
        read_frames(written)
    (written / MANIFEST).write_text("{not json")
    with pytest.raises(ValueError, match="frames.json: not valid JSON"):
        read_frames(written)
