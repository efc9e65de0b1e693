"""Depth frames from robot recordings: ROS 1 bags, ROS 2 bags and MCAP files.

:func:`read_bag` reads one depth camera's images, its intrinsics and the transform tree of a
recording and returns :class:`~tpvp.frames.DepthFrame` objects posed in the world. It opens, with
the ``rosbags`` library (imported only when a bag is read):

- a ROS 1 bag (a ``.bag`` file),
- a ROS 2 bag (a rosbag2 directory with ``metadata.yaml``, sqlite3 or mcap storage), or one of its
  storage files (``.db3``, ``.mcap``), which is also how a plain MCAP file is read.

What it takes from the recording:

- ``depth_topic``: ``sensor_msgs/Image`` in ``16UC1`` / ``mono16`` (units of ``depth_scale``
  metres, 0.001 = millimetres unless given) or ``32FC1`` (metres, times ``depth_scale`` when
  given). ``is_bigendian`` and ``step`` (padded rows) are honoured.
- ``info_topic``: ``sensor_msgs/CameraInfo``. The first message is the camera; a later one with
  another size, ``K``, ``D`` or distortion model is refused (a recording with two calibrations
  would otherwise be posed with the wrong one without a word).
- ``/tf_static`` and ``/tf`` (``tf2_msgs/TFMessage``): each image is posed by the chain of
  transforms from the world frame to the camera frame at its ``header.stamp``; static transforms
  as they are, dynamic ones interpolated between the two samples around the stamp (linear in
  translation, slerp in rotation). An image whose stamp lies more than ``tf_tolerance`` seconds
  outside a dynamic transform's samples is skipped, with the reason.

The camera frame is ``camera_frame`` or else the first image's ``header.frame_id``; it must be
the **optical frame** (z forward, x right, y down, REP 103; in ROS usually ``*_optical_frame``),
and no conversion from a body-convention frame (x forward) is guessed. The world frame is
``world_frame`` or else the root of the TF tree that holds the camera frame (REP 105: ``map``,
``odom`` or ``world``). Leading slashes of frame ids (tf1) are dropped.

Bad input raises :class:`ValueError` naming what is wrong: a path that is not a bag, a topic the
bag lacks (with the topics it has), a topic of another message type, an unsupported encoding, no
``CameraInfo``, no transform chain between the two frames (with the frames the tree knows), or no
frame left after skipping (with the reasons).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from tpvp.frames import DepthFrame, camera_from_info, pose_from_matrix
from tpvp.sim.camera import Camera
from tpvp.viewspace import quaternion_to_matrix, unit_quaternion

__all__ = [
    "BAG_DEPTH_ENCODINGS",
    "DEFAULT_TF_TOLERANCE",
    "BagFrames",
    "ExtrapolationError",
    "SkippedImage",
    "TransformTree",
    "format_stamp",
    "image_array",
    "read_bag",
]

IMAGE_TYPE = "sensor_msgs/msg/Image"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPIC, TF_STATIC_TOPIC = "/tf", "/tf_static"

#: Encodings of a depth ``sensor_msgs/Image`` -> (numpy type code, default metres per unit).
BAG_DEPTH_ENCODINGS: dict[str, tuple[str, float]] = {
    "16UC1": ("u2", 0.001),
    "mono16": ("u2", 0.001),
    "32FC1": ("f4", 1.0),
}
#: Seconds an image's stamp may lie outside a dynamic transform's samples (then the nearest sample
#: is used): below one frame of a 30 Hz camera, so no image is posed from a transform a frame away.
DEFAULT_TF_TOLERANCE = 0.01


@dataclass(frozen=True)
class SkippedImage:
    """An image of the depth topic that gave no frame: its index on the topic, its header stamp
    (nanoseconds) and why."""

    index: int
    stamp: int
    reason: str


@dataclass(frozen=True)
class BagFrames:
    """What :func:`read_bag` read.

    Attributes:
        frames: The depth frames, in the order of the topic; each pose's id is ``image_NNNN``,
            NNNN the image's index on the depth topic.
        stamps: Each frame's ``header.stamp``, nanoseconds.
        world_frame: The TF frame the poses are in.
        camera_frame: The optical frame that was posed.
        skipped: The images of the topic (after ``every``) that gave no frame, with the reason.
    """

    frames: tuple[DepthFrame, ...]
    stamps: tuple[int, ...]
    world_frame: str
    camera_frame: str
    skipped: tuple[SkippedImage, ...]


class ExtrapolationError(ValueError):
    """A stamp outside a dynamic transform's samples, beyond the tolerance."""


class _Skip(Exception):
    """Why one image gives no frame (it is skipped; the bag is not refused)."""


def _slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (x, y, z, w), the shorter arc."""
    if np.dot(q0, q1) < 0:
        q1 = -q1
    # The angle from the chord, not arccos(dot): exact for nearby rotations too.
    theta = 2.0 * math.atan2(float(np.linalg.norm(q1 - q0)), float(np.linalg.norm(q1 + q0)))
    if theta < 1e-12:
        q = q0 + alpha * (q1 - q0)
    else:
        q = (math.sin((1.0 - alpha) * theta) * q0 + math.sin(alpha * theta) * q1) / math.sin(theta)
    return q / np.linalg.norm(q)


def _rigid(translation: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(quaternion)
    m[:3, 3] = translation
    return m


def _inverse(m: np.ndarray) -> np.ndarray:
    inv = np.eye(4)
    inv[:3, :3] = m[:3, :3].T
    inv[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return inv


class _Track:
    """The samples of one dynamic transform, sorted by stamp (a repeated stamp keeps its last)."""

    def __init__(self, samples: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
        by_stamp = {stamp: (t, q) for stamp, t, q in samples}
        self.stamps = np.array(sorted(by_stamp), dtype=np.int64)
        self.translations = np.array([by_stamp[s][0] for s in self.stamps.tolist()])
        self.rotations = np.array([by_stamp[s][1] for s in self.stamps.tolist()])

    def at(self, stamp: int, tolerance_ns: int, child: str) -> np.ndarray:
        first, last = int(self.stamps[0]), int(self.stamps[-1])
        if stamp < first - tolerance_ns or stamp > last + tolerance_ns:
            raise ExtrapolationError(f"stamp {format_stamp(stamp)} s lies outside the transform to {child!r} "
                              f"({format_stamp(first)} to {format_stamp(last)} s)")
        if stamp <= first:
            return _rigid(self.translations[0], self.rotations[0])
        if stamp >= last:
            return _rigid(self.translations[-1], self.rotations[-1])
        i = int(np.searchsorted(self.stamps, stamp, side="right")) - 1
        alpha = (stamp - int(self.stamps[i])) / (int(self.stamps[i + 1]) - int(self.stamps[i]))
        translation = (1.0 - alpha) * self.translations[i] + alpha * self.translations[i + 1]
        return _rigid(translation, _slerp(self.rotations[i], self.rotations[i + 1], alpha))


class TransformTree:
    """The frames of ``/tf_static`` and ``/tf``: each child frame's parent and its pose in it.

    Add transforms with :meth:`add` (``translation`` metres and ``rotation`` (x, y, z, w) of the
    child in the parent, as ``geometry_msgs/TransformStamped`` has them), then ask
    :meth:`transform`. A child has one parent and is either static or dynamic; anything else is
    refused with ValueError naming the frame.
    """

    def __init__(self) -> None:
        self._parent: dict[str, str] = {}
        self._static: dict[str, np.ndarray] = {}
        self._samples: dict[str, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        self._tracks: dict[str, _Track] = {}

    def add(self, parent: str, child: str, stamp: int, translation: Sequence[float],
            rotation: Sequence[float], *, static: bool) -> None:
        parent, child = _frame_id(parent), _frame_id(child)
        if not parent or not child or parent == child:
            raise ValueError(f"a transform needs two different frame ids, got parent {parent!r} and child {child!r}")
        if self._parent.setdefault(child, parent) != parent:
            raise ValueError(f"TF frame {child!r} has two parents, {self._parent[child]!r} and {parent!r}")
        if (child in self._static and not static) or (child in self._samples and static):
            raise ValueError(f"TF frame {child!r} is on both /tf_static and /tf")
        t = np.asarray(translation, dtype=np.float64)
        q = np.asarray(rotation, dtype=np.float64)
        if not (np.isfinite(t).all() and np.isfinite(q).all()):
            raise ValueError(f"the transform {parent!r} -> {child!r} at {format_stamp(stamp)} s is not finite")
        q = unit_quaternion(q, f"the transform {parent!r} -> {child!r} at {format_stamp(stamp)} s: rotation")
        if static:
            self._static[child] = _rigid(t, q)  # tf2 keeps the latest static transform
        else:
            self._samples.setdefault(child, []).append((int(stamp), t, q))
            self._tracks.pop(child, None)

    @property
    def frames(self) -> list[str]:
        """Every frame the tree knows, sorted."""
        return sorted(set(self._parent) | set(self._parent.values()))

    def root(self, frame: str) -> str:
        """The topmost ancestor of ``frame`` (the frame itself when it has no parent).

        Raises ValueError when the tree does not know ``frame``.
        """
        self._require(frame, "camera")
        return self._ancestors(frame)[-1]

    def transform(self, target: str, source: str, stamp: int, *, tolerance: float = DEFAULT_TF_TOLERANCE) -> np.ndarray:
        """4x4 pose of frame ``source`` in frame ``target`` at ``stamp`` (nanoseconds).

        Raises :class:`ExtrapolationError` when ``stamp`` lies more than ``tolerance`` seconds
        outside the samples of a dynamic transform on the chain, ValueError when a frame is
        unknown or the two are not in one tree.
        """
        target, source = _frame_id(target), _frame_id(source)
        if target == source:
            return np.eye(4)
        self._require(target, "world")
        self._require(source, "camera")
        up_source, up_target = self._ancestors(source), self._ancestors(target)
        common = next((f for f in up_source if f in set(up_target)), None)
        if common is None:
            raise ValueError(f"no transform chain from the world frame {target!r} to the camera frame {source!r}: "
                             f"they are in separate TF trees (rooted at {up_target[-1]!r} and {up_source[-1]!r}); "
                             f"{self._known()}")
        tolerance_ns = int(round(tolerance * 1e9))
        common_source = self._chain(up_source[:up_source.index(common)], stamp, tolerance_ns)
        common_target = self._chain(up_target[:up_target.index(common)], stamp, tolerance_ns)
        return _inverse(common_target) @ common_source

    def _chain(self, frames: list[str], stamp: int, tolerance_ns: int) -> np.ndarray:
        """Pose of ``frames[0]`` in the parent of ``frames[-1]`` (frames listed child first)."""
        m = np.eye(4)
        for frame in frames:
            m = self._edge(frame, stamp, tolerance_ns) @ m
        return m

    def _edge(self, child: str, stamp: int, tolerance_ns: int) -> np.ndarray:
        if child in self._static:
            return self._static[child]
        if child not in self._tracks:
            self._tracks[child] = _Track(self._samples[child])
        return self._tracks[child].at(stamp, tolerance_ns, child)

    def _ancestors(self, frame: str) -> list[str]:
        chain = [_frame_id(frame)]
        while chain[-1] in self._parent:
            chain.append(self._parent[chain[-1]])
            if chain[-1] in chain[:-1]:
                raise ValueError(f"the TF tree has a loop through {chain[-1]!r}")
        return chain

    def _require(self, frame: str, role: str) -> None:
        frame = _frame_id(frame)
        if frame not in self._parent and frame not in self._parent.values():
            raise ValueError(f"the {role} frame {frame!r} is not in the TF tree; {self._known()}")

    def _known(self) -> str:
        frames = self.frames
        if not frames:
            return "the TF tree knows no frames (no transforms on /tf or /tf_static)"
        return f"frames it knows: {', '.join(frames)}"


def _frame_id(frame: str) -> str:
    return frame.lstrip("/")


def format_stamp(stamp: int) -> str:
    """A stamp in nanoseconds as seconds with all nine decimals (no float rounding)."""
    return f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}"


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def image_array(msg: Any, *, topic: str = "image") -> np.ndarray:
    """The pixels of a depth ``sensor_msgs/Image`` as ``(height, width)`` uint16 or float32.

    Honours ``is_bigendian`` and ``step``. ValueError naming ``topic`` for an encoding that is not
    one of :data:`BAG_DEPTH_ENCODINGS`, a ``step`` shorter than a row or too little data.
    """
    if msg.encoding not in BAG_DEPTH_ENCODINGS:
        raise ValueError(f"{topic}: depth image encoding {msg.encoding!r} is not supported; "
                         f"use one of {', '.join(BAG_DEPTH_ENCODINGS)}")
    kind, _ = BAG_DEPTH_ENCODINGS[msg.encoding]
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row = width * dtype.itemsize
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if height <= 0 or width <= 0:
        raise ValueError(f"{topic}: the image is {width} x {height} pixels")
    if step < row:
        raise ValueError(f"{topic}: step {step} is shorter than a row of {width} {msg.encoding} pixels ({row} bytes)")
    if data.size < step * height:
        raise ValueError(f"{topic}: {data.size} bytes of data are too few for {height} rows of step {step}")
    rows = data[:step * height].reshape(height, step)[:, :row]
    return np.ascontiguousarray(rows).view(dtype).astype(np.dtype(kind))


def _open_reader(path: Path) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise ValueError(f"{path}: no such file or directory")
    if path.is_file() and path.suffix != ".bag":
        with path.open("rb") as f:
            if f.read(9) == b"#ROSBAG V":
                raise ValueError(f"{path}: a ROS 1 bag is read only under a name ending in .bag")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise ValueError(f"{path}: a directory is read as a ROS 2 bag, but it has no metadata.yaml")
    # The typestore only serves bags without embedded message definitions.
    store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE
    try:
        reader = AnyReader([path], default_typestore=get_typestore(store))
        reader.open()
    except Exception as exc:  # rosbags raises its own errors, and struct / sqlite errors for corrupt files
        raise ValueError(f"{path}: not a readable ROS bag or MCAP file ({_first_line(exc)})") from None
    return reader


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _topic_types(reader: Any) -> dict[str, str | None]:
    return {name: info.msgtype for name, info in reader.topics.items()}


def _require_topic(path: Path, topics: dict[str, str | None], topic: str, msgtype: str, role: str) -> None:
    if topic not in topics:
        have = ", ".join(f"{name} ({kind})" for name, kind in sorted(topics.items())) or "none"
        raise ValueError(f"{path}: the {role} topic {topic!r} is not in the bag; its topics: {have}")
    if topics[topic] != msgtype:
        raise ValueError(f"{path}: the {role} topic {topic!r} has message type {topics[topic]}, not {msgtype}")


def _messages(reader: Any, topic: str) -> Iterator[Any]:
    connections = [c for c in reader.connections if c.topic == topic]
    for connection, _, raw in reader.messages(connections=connections):
        yield reader.deserialize(raw, connection.msgtype)


def _field(msg: Any, name: str) -> Any:
    """A CameraInfo field by its ROS 2 name (``k``) or its ROS 1 name (``K``)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def _camera_fields(msg: Any) -> tuple:
    return (int(msg.width), int(msg.height), str(msg.distortion_model),
            tuple(float(x) for x in _field(msg, "k")), tuple(float(x) for x in _field(msg, "d")))


def _read_camera(reader: Any, topic: str, max_range: float | None) -> Camera:
    first: tuple | None = None
    for msg in _messages(reader, topic):
        fields = _camera_fields(msg)
        if first is None:
            first = fields
            if max(int(msg.binning_x), int(msg.binning_y)) > 1:
                raise ValueError(f"{topic}: binned CameraInfo (binning {msg.binning_x} x {msg.binning_y}) "
                                 "is not supported")
        elif fields != first:
            what = [name for name, a, b in zip(("width", "height", "distortion_model", "K", "D"), first, fields)
                    if a != b]
            raise ValueError(f"{topic}: the CameraInfo at {format_stamp(_stamp(msg.header))} s differs from the "
                             f"first one in {', '.join(what)}; a recording must have one calibration")
    if first is None:
        raise ValueError(f"{topic}: the bag has no CameraInfo message on this topic")
    width, height, model, k, d = first
    extra = {} if max_range is None else {"max_range": max_range}
    try:
        return camera_from_info(width=width, height=height, K=k, D=d, distortion_model=model, **extra)
    except ValueError as exc:
        raise ValueError(f"{topic}: {exc}") from None


def _read_tree(reader: Any, topics: dict[str, str | None], path: Path) -> TransformTree:
    tree = TransformTree()
    for topic in (TF_STATIC_TOPIC, TF_TOPIC):
        if topic not in topics:
            continue
        _require_topic(path, topics, topic, TF_TYPE, "TF")
        for msg in _messages(reader, topic):
            for tf in msg.transforms:
                t, r = tf.transform.translation, tf.transform.rotation
                tree.add(tf.header.frame_id, tf.child_frame_id, _stamp(tf.header), (t.x, t.y, t.z),
                         (r.x, r.y, r.z, r.w), static=topic == TF_STATIC_TOPIC)
    return tree


def _check_options(every: int, max_frames: int | None, depth_scale: float | None, max_range: float | None,
                   tf_tolerance: float) -> None:
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be a positive integer, got {every!r}")
    if max_frames is not None and (isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 1):
        raise ValueError(f"max_frames must be a positive integer or None, got {max_frames!r}")
    for name, value in (("depth_scale", depth_scale), ("max_range", max_range)):
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number of metres, got {value!r}")
    if not (isinstance(tf_tolerance, (int, float)) and math.isfinite(tf_tolerance) and tf_tolerance >= 0):
        raise ValueError(f"tf_tolerance must be a number of seconds >= 0, got {tf_tolerance!r}")


def read_bag(path: str | os.PathLike, *, depth_topic: str, info_topic: str, camera_frame: str | None = None,
             world_frame: str | None = None, max_frames: int | None = None, every: int = 1,
             depth_scale: float | None = None, max_range: float | None = None,
             tf_tolerance: float = DEFAULT_TF_TOLERANCE) -> BagFrames:
    """The depth frames of one camera in a ROS 1 / ROS 2 bag or an MCAP file (module docstring).

    Args:
        path: A ``.bag`` file, a rosbag2 directory, or a ``.db3`` / ``.mcap`` storage file.
        depth_topic: The ``sensor_msgs/Image`` depth topic.
        info_topic: The ``sensor_msgs/CameraInfo`` topic of that camera.
        camera_frame: The camera's optical frame; default: the first image's ``header.frame_id``
            (a later image whose frame id differs is skipped).
        world_frame: The frame the poses are in; default: the root of the camera frame's TF tree.
        max_frames: Stop after this many frames.
        every: Take every ``every``-th image of the topic (counting from its first), before any
            is skipped.
        depth_scale: Metres per unit of the image; default 0.001 for 16-bit, 1 for float images.
        max_range: The camera's largest valid depth ray, metres (CameraInfo has none; default
            that of :func:`~tpvp.frames.camera_from_info`).
        tf_tolerance: Seconds a stamp may lie outside a dynamic transform's samples.

    Raises:
        ValueError: See the module docstring.
    """
    _check_options(every, max_frames, depth_scale, max_range, tf_tolerance)
    path = Path(path)
    reader = _open_reader(path)
    try:
        topics = _topic_types(reader)
        _require_topic(path, topics, depth_topic, IMAGE_TYPE, "depth")
        _require_topic(path, topics, info_topic, INFO_TYPE, "camera info")
        camera = _read_camera(reader, info_topic, max_range)
        tree = _read_tree(reader, topics, path)
        return _read_frames(reader, tree, camera, depth_topic=depth_topic, camera_frame=camera_frame,
                            world_frame=world_frame, max_frames=max_frames, every=every,
                            depth_scale=depth_scale, tf_tolerance=tf_tolerance)
    finally:
        reader.close()


def _read_frames(reader: Any, tree: TransformTree, camera: Camera, *, depth_topic: str, camera_frame: str | None,
                 world_frame: str | None, max_frames: int | None, every: int, depth_scale: float | None,
                 tf_tolerance: float) -> BagFrames:
    frames: list[DepthFrame] = []
    stamps: list[int] = []
    skipped: list[SkippedImage] = []
    source = _frame_id(camera_frame) if camera_frame else None
    target = _frame_id(world_frame) if world_frame else None
    seen = 0
    for index, msg in enumerate(_messages(reader, depth_topic)):
        if index % every:
            continue
        seen += 1
        stamp = _stamp(msg.header)
        if source is None:  # the first image names the camera frame
            source = _frame_id(msg.header.frame_id)
            if not source:
                raise ValueError(f"{depth_topic}: image {index} has no header.frame_id; name the camera frame")
        target = target or tree.root(source)
        try:
            if camera_frame is None and _frame_id(msg.header.frame_id) != source:
                raise _Skip(f"its frame id {_frame_id(msg.header.frame_id)!r} is not the first image's {source!r}")
            frames.append(_image_frame(msg, f"image_{index:04d}", camera, tree.transform(
                target, source, stamp, tolerance=tf_tolerance), depth_topic=depth_topic, depth_scale=depth_scale))
        except (_Skip, ExtrapolationError) as exc:
            skipped.append(SkippedImage(index, stamp, str(exc)))
            continue
        stamps.append(stamp)
        if max_frames is not None and len(frames) >= max_frames:
            break
    if not frames:
        raise ValueError(f"{depth_topic}: no frame left: {_why_none(seen, skipped)}")
    return BagFrames(tuple(frames), tuple(stamps), target or "", source or "", tuple(skipped))


def _image_frame(msg: Any, name: str, camera: Camera, matrix: np.ndarray, *, depth_topic: str,
                 depth_scale: float | None) -> DepthFrame:
    """The frame of one depth image at pose ``matrix``; :class:`_Skip` when the image is unusable."""
    try:
        pixels = image_array(msg, topic=depth_topic)
    except ValueError as exc:
        if msg.encoding not in BAG_DEPTH_ENCODINGS:
            raise  # the topic's encoding, not this image, is the problem
        raise _Skip(str(exc).removeprefix(f"{depth_topic}: ")) from None
    scale = BAG_DEPTH_ENCODINGS[msg.encoding][1] if depth_scale is None else depth_scale
    if pixels.dtype.kind == "f" and scale != 1.0:  # check_depth_image takes float images as metres
        pixels, scale = pixels * np.float32(scale), 1.0
    pose = pose_from_matrix(matrix, name=name)
    try:
        return DepthFrame.from_image(pixels, camera, position=pose.position, orientation=pose.orientation,
                                     depth_scale=scale, name=name)
    except ValueError as exc:
        raise _Skip(str(exc).removeprefix(f"{name}: ")) from None


def _why_none(seen: int, skipped: list[SkippedImage]) -> str:
    if not seen:
        return "the topic has no images"
    shown = "; ".join(f"image {s.index}: {s.reason}" for s in skipped[:3])
    more = f"; and {len(skipped) - 3} more" if len(skipped) > 3 else ""
    return f"all {seen} images read were skipped: {shown}{more}"
