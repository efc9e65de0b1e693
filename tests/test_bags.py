"""Reading depth frames from ROS 1 / ROS 2 bags and MCAP files, written here with rosbags' own
writers: depths, intrinsics and the interpolated optical pose against numpy / scipy expectations."""

import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from tpvp.cli import main
from tpvp.data.bags import ExtrapolationError, TransformTree, read_bag
from tpvp.data.frames_dir import read_frames

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

DEPTH, INFO = "/camera/depth/image_rect_raw", "/camera/depth/camera_info"
OPTICAL = "camera_optical_frame"
WIDTH, HEIGHT = 64, 48
K = (60.0, 0.0, 31.5, 0.0, 61.0, 23.5, 0.0, 0.0, 1.0)
D = (0.01, -0.002, 0.0005, -0.0003, 0.0001)
T0 = 1_700_000_000 * 10**9  # nanoseconds; a real epoch stamp, so interpolation must work in integers
SAMPLE_TIMES = np.arange(11) * 0.1  # the dynamic base -> camera_link transform, seconds after T0
IMAGE_TIMES = (-0.004, 0.03, 0.25, 0.5, 0.77, 1.0, 1.5)  # the last lies outside the samples

STATIC = {  # child: (parent, translation, rotation (x, y, z, w))
    "base": ("world", (1.0, 2.0, 0.0), Rotation.from_euler("z", 30, degrees=True).as_quat()),
    OPTICAL: ("camera_link", (0.01, -0.02, 0.003), (-0.5, 0.5, -0.5, 0.5)),
    "wheel": ("base", (0.2, -0.3, 0.05), Rotation.from_euler("x", 90, degrees=True).as_quat()),
    "other_optical": ("lab", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0)),
}


def _sample(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The camera_link pose in base at sample k: moving and turning about a changing axis."""
    translation = np.array([0.3 + 0.05 * k, 0.1 * np.sin(k), 0.8 + 0.02 * k])
    rotation = Rotation.from_rotvec([0.1 * k, 0.05 * k, -0.2 + 0.03 * k]).as_quat()
    return translation, rotation


def _matrix(translation, quaternion) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    m[:3, 3] = translation
    return m


def expected_pose(seconds: float, world: str = "world") -> np.ndarray:
    """World -> optical frame at ``seconds`` after T0, with scipy's slerp and numpy's interp."""
    t = float(np.clip(seconds, SAMPLE_TIMES[0], SAMPLE_TIMES[-1]))
    samples = [_sample(k) for k in range(len(SAMPLE_TIMES))]
    translations = np.array([s[0] for s in samples])
    rotation = Slerp(SAMPLE_TIMES, Rotation.from_quat([s[1] for s in samples]))([t])[0]
    base_link = np.eye(4)
    base_link[:3, :3] = rotation.as_matrix()
    base_link[:3, 3] = [np.interp(t, SAMPLE_TIMES, translations[:, i]) for i in range(3)]
    world_base = _matrix(*STATIC["base"][1:])
    link_optical = _matrix(*STATIC[OPTICAL][1:])
    if world == "base":
        return base_link @ link_optical
    return world_base @ base_link @ link_optical


def depth_metres(k: int) -> np.ndarray:
    """Image k: a tilted plane (Z + 0.2 X - 0.1 Y = 0.6 + 0.01 k) with seeded noise and holes."""
    rng = np.random.default_rng(100 + k)
    x = (np.arange(WIDTH) - K[2]) / K[0]
    y = (np.arange(HEIGHT)[:, None] - K[5]) / K[4]
    z = (0.6 + 0.01 * k) / (1.0 + 0.2 * x - 0.1 * y) + rng.normal(0, 0.0005, (HEIGHT, WIDTH))
    z[rng.random((HEIGHT, WIDTH)) < 0.05] = np.nan
    return z


def metres(units: np.ndarray, scale: float = 0.001) -> np.ndarray:
    """What a 16-bit image must read as: float32 units times the scale, 0 for no return."""
    return np.where(units > 0, units.astype(np.float32) * np.float32(scale), 0)


def image_pixels(k: int, encoding: str) -> np.ndarray:
    z = depth_metres(k)
    if encoding == "32FC1":
        return z.astype(np.float32)
    return np.where(np.isnan(z), 0, np.rint(z * 1000)).astype(np.uint16)


class BagWriter:
    """Messages for one recording, serialised with the typestore of a ROS 1 or ROS 2 store."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.ros1 = kind == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:  # noetic's store lacks tf2_msgs; a ROS 1 bag embeds the definition
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.messages: list[tuple[str, str, int, object]] = []
        self.topics: dict[str, str] = {}

    def _header(self, stamp: int, frame_id: str):
        t = self.store.types
        time = t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        extra = {"seq": 0} if self.ros1 else {}
        return t["std_msgs/msg/Header"](**extra, stamp=time, frame_id=frame_id)

    def add(self, topic: str, msgtype: str, stamp: int, msg: object) -> None:
        self.topics.setdefault(topic, msgtype)
        self.messages.append((topic, msgtype, stamp, msg))

    def image(self, stamp: int, pixels: np.ndarray, encoding: str, *, frame_id: str = OPTICAL,
              bigendian: bool = False, pad: int = 0, topic: str = DEPTH) -> None:
        height, width = pixels.shape
        dtype = pixels.dtype.newbyteorder(">" if bigendian else "<")
        rows = np.frombuffer(pixels.astype(dtype).tobytes(), np.uint8).reshape(height, -1)
        rows = np.hstack([rows, np.full((height, pad), 0xAB, np.uint8)])  # padding the reader must ignore
        msg = self.store.types["sensor_msgs/msg/Image"](
            header=self._header(stamp, frame_id), height=height, width=width, encoding=encoding,
            is_bigendian=int(bigendian), step=rows.shape[1], data=rows.ravel())
        self.add(topic, "sensor_msgs/msg/Image", stamp, msg)

    def info(self, stamp: int, *, width: int = WIDTH, height: int = HEIGHT, k=K, d=D) -> None:
        t = self.store.types
        roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        projection = np.hstack([np.reshape(k, (3, 3)), np.zeros((3, 1))]).ravel()
        arrays = (np.array(d), np.array(k), np.eye(3).ravel(), projection)
        msg = t["sensor_msgs/msg/CameraInfo"](
            header=self._header(stamp, OPTICAL), height=height, width=width, distortion_model="plumb_bob",
            **dict(zip(names, arrays)), binning_x=0, binning_y=0, roi=roi)
        self.add(INFO, "sensor_msgs/msg/CameraInfo", stamp, msg)

    def tf(self, stamp: int, transforms: list[tuple[str, str, tuple, tuple]], *, static: bool) -> None:
        t = self.store.types
        slash = "/" if self.ros1 else ""  # tf1-style ids in the ROS 1 bag: the reader drops the slash
        stamped = [t["geometry_msgs/msg/TransformStamped"](
            header=self._header(stamp, slash + parent), child_frame_id=slash + child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=float(tr[0]), y=float(tr[1]), z=float(tr[2])),
                rotation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))))
            for parent, child, tr, q in transforms]
        self.add("/tf_static" if static else "/tf", "tf2_msgs/msg/TFMessage", stamp,
                 t["tf2_msgs/msg/TFMessage"](transforms=stamped))

    def write(self, path):
        """Write the bag; returns the path to read (the .mcap file itself for ``plain_mcap``)."""
        if self.ros1:
            path = path.with_suffix(".bag")
            writer = Writer1(path)
        else:
            plugin = StoragePlugin.SQLITE3 if self.kind == "sqlite3" else StoragePlugin.MCAP
            writer = Writer2(path, version=9, storage_plugin=plugin)
        with writer:
            connections = {topic: writer.add_connection(topic, msgtype, typestore=self.store)
                           for topic, msgtype in self.topics.items()}
            for topic, msgtype, stamp, msg in sorted(self.messages, key=lambda m: m[2]):
                raw = (self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr)(msg, msgtype)
                writer.write(connections[topic], stamp, raw)
        if self.kind == "plain_mcap":
            plain = path.parent / f"{path.name}.mcap"
            shutil.copy(path / f"{path.name}.mcap", plain)
            return plain
        return path


def stamp_of(seconds: float) -> int:
    return T0 + int(round(seconds * 1e9))


def recording(kind: str = "sqlite3", *, encoding: str = "16UC1", tf: bool = True, info: bool = True,
              image_times=IMAGE_TIMES, **image_options) -> BagWriter:
    bag = BagWriter(kind)
    if tf:
        bag.tf(T0, [(parent, child, tr, q) for child, (parent, tr, q) in STATIC.items()], static=True)
        for k, seconds in enumerate(SAMPLE_TIMES):
            bag.tf(stamp_of(seconds), [("base", "camera_link", *_sample(k))], static=False)
    for k, seconds in enumerate(image_times):
        if info:
            bag.info(stamp_of(seconds))
        bag.image(stamp_of(seconds), image_pixels(k, encoding), encoding, **image_options)
    if not info:
        bag.topics.setdefault(INFO, "sensor_msgs/msg/CameraInfo")  # the topic, without a message
    return bag


@pytest.fixture(scope="module")
def standard_bag(tmp_path_factory):
    """The recording most tests read (writing a bag is the slow part of a test)."""
    return recording().write(tmp_path_factory.mktemp("standard") / "rec")


def assert_pose(frame, expected: np.ndarray) -> None:
    np.testing.assert_allclose(frame.pose.position, expected[:3, 3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(frame.pose.rotation, expected[:3, :3], rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap", "plain_mcap"])
def test_frames_depth_camera_and_interpolated_pose_round_trip(tmp_path, standard_bag, kind):
    path = standard_bag if kind == "sqlite3" else recording(kind).write(tmp_path / "rec")
    result = read_bag(path, depth_topic=DEPTH, info_topic=INFO)

    assert result.world_frame == "world" and result.camera_frame == OPTICAL
    assert [f.pose.id for f in result.frames] == [f"image_{i:04d}" for i in range(6)]
    assert result.stamps == tuple(stamp_of(s) for s in IMAGE_TIMES[:6])
    [skipped] = result.skipped
    assert skipped.index == 6 and skipped.stamp == stamp_of(1.5)
    assert "outside the transform to 'camera_link'" in skipped.reason and "1700000001.500000000" in skipped.reason
    for k, frame in enumerate(result.frames):
        np.testing.assert_array_equal(frame.depth, metres(image_pixels(k, "16UC1")))
        assert_pose(frame, expected_pose(IMAGE_TIMES[k]))
        assert frame.view_id is None
    camera = result.frames[0].camera
    assert (camera.width, camera.height) == (WIDTH, HEIGHT)
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (K[0], K[4], K[2], K[5])
    assert camera.distortion == D


def test_the_first_image_within_tolerance_takes_the_first_sample_and_a_tighter_tolerance_skips_it(standard_bag):
    path = standard_bag
    assert_pose(read_bag(path, depth_topic=DEPTH, info_topic=INFO).frames[0], expected_pose(0.0))
    tight = read_bag(path, depth_topic=DEPTH, info_topic=INFO, tf_tolerance=0.001)
    assert [s.index for s in tight.skipped] == [0, 6]
    assert tight.frames[0].pose.id == "image_0001"


@pytest.mark.parametrize("encoding, bigendian, pad", [
    ("16UC1", True, 6), ("mono16", False, 6), ("mono16", True, 0),
    ("32FC1", False, 0), ("32FC1", True, 0), ("32FC1", False, 6), ("32FC1", True, 4),
])
def test_encodings_byte_order_and_row_padding(tmp_path, encoding, bigendian, pad):
    pixel_encoding = "32FC1" if encoding == "32FC1" else "16UC1"
    bag = recording(encoding=pixel_encoding, image_times=IMAGE_TIMES[1:3], bigendian=bigendian, pad=pad)
    for _, _, _, msg in bag.messages:
        if hasattr(msg, "encoding"):
            msg.encoding = encoding
    result = read_bag(bag.write(tmp_path / "rec"), depth_topic=DEPTH, info_topic=INFO)
    for k, frame in enumerate(result.frames):
        pixels = image_pixels(k, pixel_encoding)
        if encoding == "32FC1":
            expected = np.where(np.isfinite(pixels), pixels, 0)
        else:
            expected = metres(pixels)
        np.testing.assert_array_equal(frame.depth, expected)
    assert len(result.frames) == 2


def test_depth_scale_applies_to_16_bit_and_float_images(tmp_path):
    path16 = recording(image_times=IMAGE_TIMES[1:2]).write(tmp_path / "a")
    path32 = recording(encoding="32FC1", image_times=IMAGE_TIMES[1:2]).write(tmp_path / "b")
    frame16 = read_bag(path16, depth_topic=DEPTH, info_topic=INFO, depth_scale=0.0005, max_range=2.0).frames[0]
    frame32 = read_bag(path32, depth_topic=DEPTH, info_topic=INFO, depth_scale=0.5).frames[0]
    np.testing.assert_array_equal(frame16.depth, metres(image_pixels(0, "16UC1"), 0.0005))
    assert frame16.camera.max_range == 2.0
    pixels = image_pixels(0, "32FC1")
    np.testing.assert_array_equal(frame32.depth, np.where(np.isfinite(pixels), pixels * np.float32(0.5), 0))


def test_every_and_max_frames(standard_bag):
    path = standard_bag
    every = read_bag(path, depth_topic=DEPTH, info_topic=INFO, every=2)
    assert [f.pose.id for f in every.frames] == ["image_0000", "image_0002", "image_0004"]
    assert every.skipped[0].index == 6
    np.testing.assert_array_equal(every.frames[2].depth, metres(image_pixels(4, "16UC1")))
    assert_pose(every.frames[2], expected_pose(IMAGE_TIMES[4]))
    capped = read_bag(path, depth_topic=DEPTH, info_topic=INFO, every=3, max_frames=2)
    assert [f.pose.id for f in capped.frames] == ["image_0000", "image_0003"]
    assert capped.skipped == ()


def test_named_world_and_camera_frames(standard_bag):
    path = standard_bag
    in_base = read_bag(path, depth_topic=DEPTH, info_topic=INFO, world_frame="base")
    assert in_base.world_frame == "base"
    assert_pose(in_base.frames[2], expected_pose(IMAGE_TIMES[2], world="base"))
    # A world frame on another branch of the tree: the chain goes up to base and down to the wheel.
    in_wheel = read_bag(path, depth_topic=DEPTH, info_topic=INFO, world_frame="/wheel")
    wheel = _matrix(*STATIC["wheel"][1:])
    assert_pose(in_wheel.frames[2], np.linalg.inv(wheel) @ expected_pose(IMAGE_TIMES[2], world="base"))
    link = read_bag(path, depth_topic=DEPTH, info_topic=INFO, camera_frame="camera_link")
    assert link.camera_frame == "camera_link"
    assert_pose(link.frames[2], expected_pose(IMAGE_TIMES[2]) @ np.linalg.inv(_matrix(*STATIC[OPTICAL][1:])))


def test_an_image_of_another_frame_id_is_skipped(tmp_path):
    bag = recording(image_times=IMAGE_TIMES[:3])
    bag.messages[-1][3].header.frame_id = "camera_link"
    result = read_bag(bag.write(tmp_path / "rec"), depth_topic=DEPTH, info_topic=INFO)
    assert len(result.frames) == 2
    assert result.skipped[0].reason == f"its frame id 'camera_link' is not the first image's '{OPTICAL}'"


def test_an_image_of_another_size_is_skipped_and_none_left_is_an_error(tmp_path):
    bag = recording(image_times=IMAGE_TIMES[1:3])
    bag.image(stamp_of(0.6), np.full((24, 32), 700, np.uint16), "16UC1")
    result = read_bag(bag.write(tmp_path / "rec"), depth_topic=DEPTH, info_topic=INFO)
    assert len(result.frames) == 2
    assert "32 x 24 pixels but the camera's intrinsics are for 64 x 48" in result.skipped[0].reason

    small = BagWriter("sqlite3")
    small.tf(T0, [("world", OPTICAL, (0, 0, 0), (0, 0, 0, 1))], static=True)
    small.info(T0)
    small.image(T0, np.full((24, 32), 700, np.uint16), "16UC1")
    with pytest.raises(ValueError, match="no frame left: all 1 images read were skipped: "
                                         "image 0: depth image is 32 x 24"):
        read_bag(small.write(tmp_path / "small"), depth_topic=DEPTH, info_topic=INFO)


def test_a_bag_without_a_dynamic_transform_needs_none(tmp_path):
    bag = BagWriter("mcap")
    bag.tf(T0, [("map", OPTICAL, (1, 2, 3), (0, 0, 0, 1))], static=True)
    bag.info(T0)
    bag.image(T0 + 5 * 10**9, image_pixels(0, "16UC1"), "16UC1")
    frame = read_bag(bag.write(tmp_path / "rec"), depth_topic=DEPTH, info_topic=INFO).frames[0]
    np.testing.assert_array_equal(frame.pose.position, [1, 2, 3])


# ---------------------------------------------------------------- errors


@pytest.mark.parametrize("name, content, message", [
    ("notes.txt", b"hello", r"notes.txt: not a readable ROS bag or MCAP file \(Unrecognized storage format '.txt'\)"),
    ("broken.bag", b"garbage", r"broken.bag: not a readable ROS bag or MCAP file \(File magic is invalid"),
    ("broken.mcap", b"garbage", r"broken.mcap: not a readable ROS bag or MCAP file"),
    ("folder", None, r"folder: a directory is read as a ROS 2 bag, but it has no metadata.yaml"),
    ("missing.bag", "absent", r"missing.bag: no such file or directory"),
])
def test_a_path_that_is_not_a_bag(tmp_path, name, content, message):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        read_bag(path, depth_topic=DEPTH, info_topic=INFO)


def test_a_ros1_bag_under_another_name(tmp_path):
    path = recording("ros1", image_times=IMAGE_TIMES[:1]).write(tmp_path / "rec")
    renamed = path.rename(tmp_path / "recording")
    with pytest.raises(ValueError, match="a ROS 1 bag is read only under a name ending in .bag"):
        read_bag(renamed, depth_topic=DEPTH, info_topic=INFO)


def test_missing_topics_are_named_with_the_topics_the_bag_has(tmp_path, standard_bag):
    path = standard_bag
    with pytest.raises(ValueError) as info:
        read_bag(path, depth_topic="/camera/depth", info_topic=INFO)
    assert "the depth topic '/camera/depth' is not in the bag; its topics: " in str(info.value)
    assert f"{DEPTH} (sensor_msgs/msg/Image)" in str(info.value)
    assert f"{INFO} (sensor_msgs/msg/CameraInfo)" in str(info.value)
    assert "/tf (tf2_msgs/msg/TFMessage)" in str(info.value)
    with pytest.raises(ValueError, match="the camera info topic '/info' is not in the bag"):
        read_bag(path, depth_topic=DEPTH, info_topic="/info")


def test_a_topic_of_the_wrong_type(tmp_path, standard_bag):
    path = standard_bag
    with pytest.raises(ValueError, match=f"the camera info topic '{DEPTH}' has message type sensor_msgs/msg/Image, "
                                         "not sensor_msgs/msg/CameraInfo"):
        read_bag(path, depth_topic=DEPTH, info_topic=DEPTH)
    with pytest.raises(ValueError, match=f"the depth topic '{INFO}' has message type sensor_msgs/msg/CameraInfo"):
        read_bag(path, depth_topic=INFO, info_topic=INFO)


def test_an_unsupported_encoding_names_the_topic(tmp_path):
    bag = recording(image_times=IMAGE_TIMES[:1])
    bag.messages[-1][3].encoding = "rgb8"
    with pytest.raises(ValueError, match=f"{DEPTH}: depth image encoding 'rgb8' is not supported; "
                                         "use one of 16UC1, mono16, 32FC1"):
        read_bag(bag.write(tmp_path / "rec"), depth_topic=DEPTH, info_topic=INFO)


def test_a_malformed_image_is_skipped(tmp_path):
    bag = recording(image_times=IMAGE_TIMES[1:3])
    bag.messages[-1][3].step = 100  # shorter than a row of 64 16-bit pixels
    result = read_bag(bag.write(tmp_path / "rec"), depth_topic=DEPTH, info_topic=INFO)
    assert len(result.frames) == 1
    assert result.skipped[0].reason == "step 100 is shorter than a row of 64 16UC1 pixels (128 bytes)"


def test_no_camera_info_and_a_changed_calibration(tmp_path):
    with pytest.raises(ValueError, match=f"{INFO}: the bag has no CameraInfo message on this topic"):
        read_bag(recording(info=False).write(tmp_path / "a"), depth_topic=DEPTH, info_topic=INFO)
    bag = recording(image_times=IMAGE_TIMES[:2])
    bag.info(stamp_of(0.9), k=(61.0, 0.0, 31.5, 0.0, 61.0, 23.5, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"the CameraInfo at 1700000000.900000000 s differs from the first one in K"):
        read_bag(bag.write(tmp_path / "b"), depth_topic=DEPTH, info_topic=INFO)
    bag = recording(image_times=IMAGE_TIMES[:1])
    bag.messages = [m for m in bag.messages if m[0] != INFO]
    bag.info(T0, k=(0.0,) * 9)  # an uncalibrated camera
    with pytest.raises(ValueError, match=f"{INFO}: camera K must be"):
        read_bag(bag.write(tmp_path / "c"), depth_topic=DEPTH, info_topic=INFO)


def test_frames_without_a_transform_chain(tmp_path, standard_bag):
    path = standard_bag
    known = "frames it knows: base, camera_link, camera_optical_frame, lab, other_optical, wheel, world"
    with pytest.raises(ValueError, match="no transform chain from the world frame 'world' to the camera frame "
                                         "'other_optical': they are in separate TF trees "
                                         "\\(rooted at 'world' and 'lab'\\); " + known):
        read_bag(path, depth_topic=DEPTH, info_topic=INFO, camera_frame="other_optical", world_frame="world")
    with pytest.raises(ValueError, match="the world frame 'map' is not in the TF tree; " + known):
        read_bag(path, depth_topic=DEPTH, info_topic=INFO, world_frame="map")
    with pytest.raises(ValueError, match="the camera frame 'depth_optical' is not in the TF tree; " + known):
        read_bag(path, depth_topic=DEPTH, info_topic=INFO, camera_frame="depth_optical")
    bare = recording(tf=False, image_times=IMAGE_TIMES[:1]).write(tmp_path / "bare")
    with pytest.raises(ValueError, match=f"the camera frame '{OPTICAL}' is not in the TF tree; the TF tree knows "
                                         "no frames \\(no transforms on /tf or /tf_static\\)"):
        read_bag(bare, depth_topic=DEPTH, info_topic=INFO)


def test_no_frame_left_says_why(tmp_path):
    path = recording(image_times=(2.0, 2.5)).write(tmp_path / "rec")
    with pytest.raises(ValueError, match=f"{DEPTH}: no frame left: all 2 images read were skipped: image 0: "
                                         "stamp 1700000002.000000000 s lies outside the transform to 'camera_link' "
                                         "\\(1700000000.000000000 to 1700000001.000000000 s\\); image 1: "):
        read_bag(path, depth_topic=DEPTH, info_topic=INFO)
    bag = recording(image_times=())
    bag.topics.setdefault(DEPTH, "sensor_msgs/msg/Image")
    bag.info(T0)
    with pytest.raises(ValueError, match=f"{DEPTH}: no frame left: the topic has no images"):
        read_bag(bag.write(tmp_path / "empty"), depth_topic=DEPTH, info_topic=INFO)


@pytest.mark.parametrize("option, value, message", [
    ("every", 0, "every must be a positive integer"),
    ("max_frames", 0, "max_frames must be a positive integer or None"),
    ("depth_scale", -1.0, "depth_scale must be a positive number"),
    ("max_range", float("nan"), "max_range must be a positive number"),
    ("tf_tolerance", -0.1, "tf_tolerance must be a number of seconds >= 0"),
])
def test_bad_options(tmp_path, option, value, message):
    with pytest.raises(ValueError, match=message):
        read_bag(tmp_path / "whatever.bag", depth_topic=DEPTH, info_topic=INFO, **{option: value})


# ---------------------------------------------------------------- the transform tree


def test_slerp_matches_scipy_for_near_and_opposite_quaternions():
    rng = np.random.default_rng(7)
    for angle in (1e-9, 1e-4, 0.5, 3.0):
        q0 = Rotation.from_rotvec(rng.normal(size=3)).as_quat()
        q1 = (Rotation.from_rotvec(angle * np.array([0.6, 0.0, 0.8])) * Rotation.from_quat(q0)).as_quat()
        tree = TransformTree()
        tree.add("a", "b", 0, (0, 0, 0), q0, static=False)
        tree.add("a", "b", 1000, (1, 2, 3), -q1, static=False)  # the other sign of the same rotation
        for stamp in (0, 250, 731, 1000):
            m = tree.transform("a", "b", stamp)
            expected = Slerp([0, 1000], Rotation.from_quat([q0, q1]))([stamp])[0].as_matrix()
            np.testing.assert_allclose(m[:3, :3], expected, rtol=0, atol=1e-12)
            np.testing.assert_allclose(m[:3, 3], np.array([1, 2, 3]) * stamp / 1000, rtol=0, atol=1e-15)


def test_tree_extrapolates_within_the_tolerance_only():
    tree = TransformTree()
    tree.add("a", "b", 10**9, (1, 0, 0), (0, 0, 0, 1), static=False)
    tree.add("a", "b", 2 * 10**9, (2, 0, 0), (0, 0, 0, 1), static=False)
    np.testing.assert_array_equal(tree.transform("a", "b", 2 * 10**9 + 9_000_000)[:3, 3], [2, 0, 0])
    with pytest.raises(ExtrapolationError, match=r"stamp 2.011000000 s lies outside the transform to 'b' "
                                                 r"\(1.000000000 to 2.000000000 s\)"):
        tree.transform("a", "b", 2 * 10**9 + 11_000_000)
    np.testing.assert_array_equal(tree.transform("a", "b", 5 * 10**9, tolerance=3.0)[:3, 3], [2, 0, 0])


def test_tree_refuses_two_parents_both_kinds_and_loops():
    tree = TransformTree()
    tree.add("a", "b", 0, (0, 0, 0), (0, 0, 0, 1), static=True)
    with pytest.raises(ValueError, match="TF frame 'b' has two parents, 'a' and 'c'"):
        tree.add("c", "b", 0, (0, 0, 0), (0, 0, 0, 1), static=True)
    with pytest.raises(ValueError, match="TF frame 'b' is on both /tf_static and /tf"):
        tree.add("a", "b", 0, (0, 0, 0), (0, 0, 0, 1), static=False)
    with pytest.raises(ValueError, match="zero quaternion"):
        tree.add("a", "d", 0, (0, 0, 0), (0, 0, 0, 0), static=True)
    with pytest.raises(ValueError, match=r"'a' -> 'd' at 0\.000000000 s: rotation must be a unit quaternion \(x, y, z, "
                                         r"w\); its norm is 2 "):
        tree.add("a", "d", 0, (0, 0, 0), (0, 0, 0, 2), static=True)
    tree.add("b", "a", 0, (0, 0, 0), (0, 0, 0, 1), static=True)
    with pytest.raises(ValueError, match="the TF tree has a loop through"):
        tree.root("b")


# ---------------------------------------------------------------- tpvp import-bag


def test_import_bag_writes_the_frames_directory(tmp_path, standard_bag, capsys):
    path = standard_bag
    out = tmp_path / "frames"
    assert main(["import-bag", str(path), "--depth-topic", DEPTH, "--info-topic", INFO, "--every", "2",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    valid = int((image_pixels(0, "16UC1") > 0).sum())
    assert printed[1].split()[:4] == ["0", "1699999999.996000000", "image_0000", str(valid)]
    assert printed[-2].startswith("skipped image 6 at 1700000001.500000000 s: stamp")
    assert printed[-1] == f"wrote 3 frames of '{OPTICAL}' in 'world' to {out / 'frames.json'}; skipped 1"
    frames = read_frames(out)
    bag = read_bag(path, depth_topic=DEPTH, info_topic=INFO, every=2)
    assert [f.pose.id for f in frames] == ["image_0000", "image_0002", "image_0004"]
    for got, want in zip(frames, bag.frames):
        assert got.camera == want.camera
        np.testing.assert_array_equal(got.pose.position, want.pose.position)
        np.testing.assert_allclose(got.pose.orientation, want.pose.orientation, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got.depth, want.depth, rtol=0, atol=0.00005 + 1e-6)


def test_import_bag_errors_end_with_status_2(tmp_path, standard_bag, capsys):
    path = standard_bag
    status = main(["import-bag", str(path), "--depth-topic", "/nope", "--info-topic", INFO,
                   "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith(f"tpvp import-bag: error: {path}: the depth topic '/nope' is not in the bag; its topics: ")
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_import_bag_fuses_the_frames(tmp_path, standard_bag, capsys):
    pytest.importorskip("tpvp.fusion")
    from tpvp.data.readers import read_cloud

    path = standard_bag
    ply = tmp_path / "fused.ply"
    assert main(["import-bag", str(path), "--depth-topic", DEPTH, "--info-topic", INFO, "--max-frames", "2",
                 "--out", str(tmp_path / "frames"), "--fuse", str(ply)]) == 0
    points = read_cloud(ply)
    assert f"fused {len(points)} points into {ply}" in capsys.readouterr().out
    frames = read_frames(tmp_path / "frames")
    seen = np.vstack([f.points() for f in frames])
    assert len(points) > 100
    assert np.all(points >= seen.min(axis=0) - 0.01) and np.all(points <= seen.max(axis=0) + 0.01)
