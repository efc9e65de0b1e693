"""The simulated world of one plant at one time: what a robot's camera reports from a view, and
what the true camera saw (the coverage is always scored on that).

Three sensors (:data:`SENSORS`):

- ``points``: the simulator behind the paper's numbers: a capture returns the centres of the
  ground-truth voxels the view sees (optionally with constant noise along the ray and dropout),
  no image;
- ``ideal``: a depth image rendered at the camera's resolution from the plant's own points
  (:class:`~tpvp.sim.sensor.DepthSensor`), exact;
- ``realistic``: the same image with the camera preset's stereo noise and flying pixels
  (:func:`~tpvp.sim.sensor.realistic_noise`, :class:`~tpvp.sim.sensor.FlyingPixels`).

Any sensor may report a pose that is off (:class:`~tpvp.sim.sensor.PoseErrorModel`: a random
error per capture and a hand-eye offset fixed for a season): the frame carries the believed pose,
and the ``points`` sensor's points are placed as the believed camera would place them. The
ground truth seen, the coverage's input, is that of the true pose.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import numpy as np

from tpvp.frames import DepthFrame
from tpvp.sim.camera import Camera, camera_from
from tpvp.sim.scanner import GROUND_TRUTH_VOXEL, TABLE_SIZE, GroundTruth, Scanner, table_triangles
from tpvp.sim.sensor import DepthNoise, DepthSensor, FlyingPixels, PoseError, PoseErrorModel, realistic_noise
from tpvp.viewspace import View, ViewSpace

__all__ = ["SENSORS", "Capture", "Sensing", "World", "add_sensing_arguments", "sensing_from_arguments", "sensing_given"]

#: The simulated sensors (the module docstring).
SENSORS = ("points", "ideal", "realistic")


@dataclass(frozen=True)
class Sensing:
    """How the simulated robot senses: sensor, camera preset, errors, seed.

    ``noise_std`` (constant Gaussian noise along the ray, metres) applies to the ``points`` and
    ``ideal`` sensors; ``realistic`` models its camera's own noise. ``dropout`` is the probability
    that a seen voxel (``points``) or pixel (images) is lost.
    """

    sensor: str = "ideal"
    camera: str = "paper"
    noise_std: float = 0.0
    dropout: float = 0.0
    pose_error: PoseError = field(default_factory=PoseError)
    hand_eye_error: PoseError = field(default_factory=PoseError)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sensor not in SENSORS:
            raise ValueError(f"sensor must be one of {list(SENSORS)}, got {self.sensor!r}")
        camera_from(self.camera)  # ValueError for an unknown preset
        if self.sensor == "realistic":
            realistic_noise(self.camera)  # ValueError for a camera without a stereo model
            if self.noise_std:
                raise ValueError("noise_std applies to the points and ideal sensors; the realistic sensor "
                                 "models its camera's own stereo noise")
        if not self.noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @property
    def images(self) -> bool:
        """The sensor returns depth frames."""
        return self.sensor != "points"

    def pose_model(self, seed: int = 0) -> PoseErrorModel:
        """The season's pose errors (one hand-eye offset per ``seed``)."""
        return PoseErrorModel(self.pose_error, self.hand_eye_error, seed=self.seed * 1000 + seed)


@dataclass(frozen=True)
class Capture:
    """One capture: the true ``view_id``, the ground-truth voxels the true camera saw
    (``voxel_ids``, for coverage), the ``points`` as the robot reports them (metres, world frame,
    at the believed pose) and the depth ``frame`` (None for the ``points`` sensor)."""

    view_id: str
    voxel_ids: np.ndarray
    points: np.ndarray
    frame: DepthFrame | None


class World:
    """One plant at one time, seen by one simulated robot.

    ``points`` ``(N, 3)`` metres is the true plant; its ground truth is voxelised at
    ``voxel_size`` (default the simulator's 2 mm). ``table``: the hemisphere setting's occluding
    plane of edge ``table_size``. ``poses``: the season's pose error model (default none).
    ``seed`` varies the noise from one cycle to the next.
    """

    def __init__(self, points: np.ndarray, sensing: Sensing = Sensing(), *, camera: Camera | None = None,
                 voxel_size: float = GROUND_TRUTH_VOXEL, table: bool = False, table_size: float = TABLE_SIZE,
                 poses: PoseErrorModel | None = None, seed: int = 0):
        self.sensing = sensing
        self.camera = camera or camera_from(sensing.camera)
        self.points = np.asarray(points, dtype=np.float64)
        self.ground_truth = GroundTruth.from_points(self.points, voxel_size)
        noise = sensing.noise_std if sensing.sensor == "points" else 0.0
        self.scanner = Scanner(self.ground_truth, camera=self.camera, table=table, table_size=table_size,
                               noise_std=noise, dropout=sensing.dropout, seed=seed)
        self.poses = poses or PoseErrorModel()
        self.sensor = None
        if sensing.images:
            if sensing.sensor == "realistic":
                depth_noise, flying = realistic_noise(sensing.camera), FlyingPixels()
            else:
                depth_noise = DepthNoise("constant", std=sensing.noise_std) if sensing.noise_std else DepthNoise()
                flying = None
            occluders = table_triangles(self.ground_truth, table_size) if table else None
            self.sensor = DepthSensor(self.points, camera=self.camera, splat_size=voxel_size / 4.0,
                                      occluders=occluders, noise=depth_noise, flying=flying,
                                      dropout=sensing.dropout, seed=seed + 1)

    def visibility(self, view_space: ViewSpace):
        """The ground truth each view of ``view_space`` sees (:meth:`Scanner.visibility`)."""
        return self.scanner.visibility(view_space)

    def capture(self, view: View) -> Capture:
        """What the robot records from the true pose ``view``."""
        scan = self.scanner.capture(view)
        believed = self.poses.believed(view)
        if self.sensor is None:
            points = scan.points
            if believed is not view:  # the camera-frame points placed at the believed pose
                points = (points - view.position) @ view.rotation @ believed.rotation.T + believed.position
            return Capture(view.id, scan.voxel_ids, points, None)
        frame = self.sensor.capture(view, reported=believed)
        return Capture(view.id, scan.voxel_ids, frame.points(), frame)


def add_sensing_arguments(parser: argparse.ArgumentParser, *, default: str) -> None:
    """``--sensor``, ``--pose-error`` and ``--hand-eye-error`` (``tpvp bench``, ``tpvp simulate``,
    ``tpvp demo``); unset they parse as None (:func:`sensing_from_arguments` applies ``default``)."""
    parser.add_argument("--sensor", choices=SENSORS, default=None,
                        help="the simulated robot's sensor: points (the paper's simulator: the true plant's "
                        "voxels a view sees), ideal (exact depth images at the camera's resolution, fused) or "
                        f"realistic (the camera's stereo noise and flying pixels); default {default}")
    parser.add_argument("--pose-error", type=_pose_error, default=None, metavar="MM,DEG",
                        help="random error of every reported camera pose (root mean square translation in mm "
                        "and rotation in degrees), e.g. 1,0.25")
    parser.add_argument("--hand-eye-error", type=_pose_error, default=None, metavar="MM,DEG",
                        help="a hand-eye calibration offset of the reported poses, fixed for a plant's season "
                        "(exactly MM and DEG in a random direction)")


def _pose_error(text: str) -> PoseError:
    try:
        return PoseError.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def sensing_from_arguments(args: argparse.Namespace, *, default: str, **fields) -> Sensing:
    """The :class:`Sensing` of parsed :func:`add_sensing_arguments` flags (``fields``: the others)."""
    return Sensing(sensor=args.sensor or default, pose_error=args.pose_error or PoseError(),
                   hand_eye_error=args.hand_eye_error or PoseError(), **fields)


def sensing_given(args: argparse.Namespace) -> bool:
    """Whether any of the :func:`add_sensing_arguments` flags was given."""
    return any(getattr(args, name) is not None for name in ("sensor", "pose_error", "hand_eye_error"))
