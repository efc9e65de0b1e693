"""A robot arm from its URDF: kinematics, joint limits and collision geometry (Pinocchio + coal).

:class:`RobotConfig` says which arm (a preset of :data:`PRESETS` or a URDF given as a path or as
XML text, with its SRDF's disabled collision pairs), where its base stands in the world frame
(metres, z up), an optional linear rail under the base, and where the camera's *optical* frame
(z forward, x right, y down: ROS REP 103) sits on the flange (the hand-eye transform).
:func:`load_robot` builds a :class:`Robot` from it:

* the Pinocchio model of rail + arm, with a ``tpvp_camera`` frame on the tool frame and a box for
  the camera body in the collision geometry;
* :class:`~tpvp.arm.timing.JointLimits` from the URDF's position and velocity limits (the
  velocity scaled by ``velocity_scale``) and the configured accelerations (a URDF has none);
* a batched forward kinematics in numpy over the model's joint placements (many configurations
  at once, for inverse kinematics over a whole view space), checked against Pinocchio's own in
  the tests.

Poses are ``(position (3,), orientation (x, y, z, w))``; a rigid transform that is not (a
non-unit quaternion, a non-finite number) is refused with a ValueError naming it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from tpvp.arm.timing import JointLimits
from tpvp.bounds import MAX_MAGNITUDE
from tpvp.viewspace import quaternion_to_matrix

__all__ = ["CAMERA_FRAME", "PRESETS", "Pose", "RailConfig", "Robot", "RobotConfig", "arm_available", "load_robot",
           "pose_matrix", "robot_data_dir"]

#: Name of the camera's optical frame added to the model.
CAMERA_FRAME = "tpvp_camera"

_UNIT = 1e-6
Vector3 = Annotated[tuple[float, float, float], Field(description="x, y, z")]


def arm_available() -> str | None:
    """None when Pinocchio and example-robot-data are installed, else why not (the ``arm`` extra)."""
    try:
        import pinocchio  # noqa: F401
    except ImportError as exc:
        return f"the arm model needs Pinocchio (pip install 'tpvp[arm]'): {exc}"
    if robot_data_dir() is None:
        return "the arm presets need example-robot-data (pip install 'tpvp[arm]')"
    return None


def robot_data_dir() -> Path | None:
    """The folder holding ``example-robot-data/robots/...`` (example-robot-data installs it under
    its cmeel prefix), or None when the package is not installed."""
    import sys

    for root in sys.path:
        share = Path(root) / "cmeel.prefix" / "share"
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    return None


class Pose(BaseModel):
    """A rigid transform: ``position`` metres and ``orientation`` a unit quaternion (x, y, z, w)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    position: Vector3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = Field((0.0, 0.0, 0.0, 1.0), description="x, y, z, w")

    @field_validator("position")
    @classmethod
    def _finite_position(cls, value):
        if not all(np.isfinite(value)) or max(abs(v) for v in value) > MAX_MAGNITUDE:
            raise ValueError(f"position must be finite numbers within {MAX_MAGNITUDE:g} m, got {list(value)}")
        return value

    @field_validator("orientation")
    @classmethod
    def _unit_orientation(cls, value):
        q = np.asarray(value, dtype=np.float64)
        if not np.isfinite(q).all():
            raise ValueError(f"orientation must be finite, got {list(value)}")
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > _UNIT:
            raise ValueError(f"orientation must be a unit quaternion (x, y, z, w); its norm is {norm:.6g}, "
                             "so this is not a rigid transform")
        return tuple(float(v) for v in q / norm)

    def matrix(self) -> np.ndarray:
        """The (4, 4) homogeneous matrix."""
        return pose_matrix(self.position, self.orientation)


def pose_matrix(position, orientation) -> np.ndarray:
    """(4, 4) matrix of a position (3,) and a unit quaternion (x, y, z, w)."""
    out = np.eye(4)
    out[:3, :3] = quaternion_to_matrix(np.asarray(orientation, dtype=np.float64))
    out[:3, 3] = np.asarray(position, dtype=np.float64)
    return out


class RailConfig(BaseModel):
    """A linear axis under the arm's base: the base moves by ``s`` along ``axis`` (world frame)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    axis: Vector3 = (1.0, 0.0, 0.0)
    lower: float = Field(-0.5, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, description="lowest s, metres")
    upper: float = Field(0.5, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, description="highest s, metres")
    velocity: float = Field(0.5, gt=0, le=MAX_MAGNITUDE, description="m/s")
    acceleration: float = Field(1.0, gt=0, le=MAX_MAGNITUDE, description="m/s^2")

    @model_validator(mode="after")
    def _check(self):
        norm = float(np.linalg.norm(self.axis))
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"rail axis must be a non-zero vector, got {list(self.axis)}")
        if not self.lower < self.upper:
            raise ValueError(f"rail lower ({self.lower}) must be below upper ({self.upper})")
        return self


class RobotConfig(BaseModel):
    """Which arm, where it stands and how the camera is mounted (see the module)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str | None = Field(None, description="One of the presets (ur5_table, ur5_rail, ur10_table); "
                               "the other fields given beside it override the preset's.")
    urdf: str | None = Field(None, description="The arm's URDF: a file path or the XML text itself. Its "
                             "collision meshes are looked up in example-robot-data's package folder.")
    srdf: str | None = Field(None, description="SRDF (path or XML) whose disable_collisions pairs are skipped.")
    tool_frame: str = Field("tool0", min_length=1, description="The flange frame the camera is mounted on.")
    base: Pose = Field(default_factory=Pose, description="The arm base's pose in the world frame.")
    mount: Pose = Field(default_factory=Pose, description="The camera optical frame in the tool frame (hand-eye).")
    rail: RailConfig | None = Field(None, description="A linear axis under the base (first joint of q).")
    velocity_scale: float = Field(0.5, gt=0, le=1, description="Fraction of the URDF's joint velocity limits used.")
    acceleration: float | tuple[float, ...] = Field(
        2.0, description="Joint accelerations, rad/s^2: one for every arm joint or one per joint (URDFs carry none).")
    camera_size: Vector3 = Field((0.09, 0.025, 0.025), description="Camera body box (x, y, z in the optical "
                                 "frame), metres, centred half its depth behind the optical centre.")

    @model_validator(mode="after")
    def _check(self):
        acc = np.atleast_1d(np.asarray(self.acceleration, dtype=np.float64))
        if not (np.isfinite(acc).all() and (acc > 0).all() and (acc <= MAX_MAGNITUDE).all()):
            raise ValueError(f"acceleration must be positive and finite, got {self.acceleration!r}")
        if min(self.camera_size) < 0:
            raise ValueError(f"camera_size must be >= 0, got {list(self.camera_size)}")
        return self

    def resolved(self) -> "RobotConfig":
        """The preset's fields under the fields this config sets itself (no preset: itself)."""
        if self.preset is None:
            if self.urdf is None:
                raise ValueError("robot needs a preset or a urdf")
            return self
        if self.preset not in PRESETS:
            raise ValueError(f"unknown robot preset {self.preset!r}; known: {sorted(PRESETS)}")
        own = self.model_dump(exclude_unset=True, exclude={"preset"})
        return PRESETS[self.preset].model_copy(update={k: getattr(self, k) for k in own})


def _ur(name: str, **fields) -> RobotConfig:
    """A UR arm of example-robot-data (``ur_description``, its URDF with +-2 pi joint limits). The
    package has one UR SRDF, the UR5's; the UR3 and UR10 URDFs name the same links."""
    return RobotConfig(urdf=f"package://example-robot-data/robots/ur_description/urdf/{name}_robot.urdf",
                       srdf="package://example-robot-data/robots/ur_description/srdf/ur5.srdf", **fields)


#: The camera on the flange: 5 cm in front of it along the flange axis, optical axis along it.
_FLANGE_CAMERA = Pose(position=(0.0, 0.0, 0.05))

#: Robot presets. Arms stand on the table the plant stands on, in the world frame of the plant
#: (the plant's base near the origin): ``ur5_table`` 0.55 m along -x from it, facing it;
#: ``ur5_rail`` on a rail along x at y = 0.45 m (a row's side), facing the row; ``ur10_table``
#: 0.75 m away. Table-top height is 0: a benchmark moves the base to its own table.
PRESETS: dict[str, RobotConfig] = {
    "ur5_table": _ur("ur5", base=Pose(position=(-0.55, 0.0, 0.0)), mount=_FLANGE_CAMERA),
    "ur5_rail": _ur("ur5", base=Pose(position=(0.0, 0.45, 0.0), orientation=(0.0, 0.0, -0.7071067811865476,
                                                                            0.7071067811865476)),
                    mount=_FLANGE_CAMERA, rail=RailConfig(axis=(1.0, 0.0, 0.0), lower=-0.6, upper=0.6)),
    "ur10_table": _ur("ur10", base=Pose(position=(-0.75, 0.0, 0.0)), mount=_FLANGE_CAMERA),
}


@dataclass(frozen=True)
class _Joint:
    parent: int  # index into the joints (-1: the world)
    placement: np.ndarray  # (4, 4) in the parent joint's frame
    axis: np.ndarray  # (3,) unit, in the joint's own frame
    revolute: bool


@dataclass(eq=False)
class Robot:
    """A loaded arm (:func:`load_robot`).

    Attributes:
        config: The resolved config it was built from.
        model: The Pinocchio model (rail joint first where there is one).
        geometry: Its collision geometry (coal), the camera body included.
        limits: Position, velocity and acceleration limits per joint of ``q``.
        fingerprint: A hash of what defines the arm (URDF text, SRDF, base, mount, rail, limits):
            equal fingerprints, equal reachability.
    """

    config: RobotConfig
    model: object
    geometry: object
    limits: JointLimits
    fingerprint: str
    camera_frame: int
    disabled_pairs: frozenset = field(default_factory=frozenset)

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @cached_property
    def _chain(self) -> tuple[list[_Joint], int, np.ndarray]:
        joints = []
        for i in range(1, self.model.njoints):
            jm = self.model.joints[i]
            kind = jm.shortname()
            axis, revolute = _joint_axis(jm, kind)
            joints.append(_Joint(int(self.model.parents[i]) - 1, self.model.jointPlacements[i].homogeneous.copy(),
                                 axis, revolute))
        frame = self.model.frames[self.camera_frame]
        return joints, int(frame.parentJoint) - 1, frame.placement.homogeneous.copy()

    def camera_poses(self, q: np.ndarray) -> np.ndarray:
        """(..., 4, 4) world poses of the camera optical frame at configurations ``q (..., nq)``."""
        return self._forward(q)[0]

    def joint_poses(self, q: np.ndarray) -> list[np.ndarray]:
        """World poses (M, 4, 4) of every joint (Pinocchio's joints 1..n, in order) at ``q (M, nq)``."""
        joints, _, _ = self._chain
        flat = np.asarray(q, dtype=np.float64).reshape(-1, self.nq)
        m = len(flat)
        frames: list[np.ndarray] = []
        for i, joint in enumerate(joints):
            parent = np.broadcast_to(np.eye(4), (m, 4, 4)) if joint.parent < 0 else frames[joint.parent]
            placed = parent @ joint.placement
            motion = np.broadcast_to(np.eye(4), (m, 4, 4)).copy()
            if joint.revolute:
                motion[:, :3, :3] = _axis_rotation(joint.axis, flat[:, i])
            else:
                motion[:, :3, 3] = flat[:, i, None] * joint.axis
            frames.append(placed @ motion)
        return frames

    def _forward(self, q: np.ndarray, jacobian: bool = False):
        """Camera poses (M, 4, 4) for ``q (M, nq)`` and, with ``jacobian``, the (M, 6, nq)
        world-frame Jacobian of the camera origin (linear rows first, then angular)."""
        joints, last, tip = self._chain
        q = np.asarray(q, dtype=np.float64)
        frames = self.joint_poses(q)
        m = len(frames[0])
        tip_pose = frames[last] @ tip
        if not jacobian:
            return tip_pose.reshape(q.shape[:-1] + (4, 4)), None
        jac = np.zeros((m, 6, self.nq))
        ancestors = _ancestors(joints, last)
        p_end = tip_pose[:, :3, 3]
        for i in ancestors:
            axis = frames[i][:, :3, :3] @ joints[i].axis
            if joints[i].revolute:
                jac[:, :3, i] = np.cross(axis, p_end - frames[i][:, :3, 3])
                jac[:, 3:, i] = axis
            else:
                jac[:, :3, i] = axis
        return tip_pose, jac

    def wrap(self, q: np.ndarray) -> np.ndarray:
        """``q (..., nq)`` with each revolute angle moved by whole turns into the turn centred on
        the middle of its limits (one representative per pose; a joint of range 4 pi keeps the
        turn around its centre)."""
        joints, _, _ = self._chain
        q = np.array(q, dtype=np.float64)
        centre = 0.5 * (self.limits.lower + self.limits.upper)
        for i, joint in enumerate(joints):
            if joint.revolute:
                q[..., i] = centre[i] + np.mod(q[..., i] - centre[i] + np.pi, 2 * np.pi) - np.pi
        return q

    def pin_camera_pose(self, q: np.ndarray) -> np.ndarray:
        """The camera pose (4, 4) at one ``q (nq,)`` by Pinocchio's own kinematics (the independent
        check of the batched one)."""
        import pinocchio as pin

        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=np.float64))
        return data.oMf[self.camera_frame].homogeneous.copy()


def _ancestors(joints: list[_Joint], index: int) -> list[int]:
    out = []
    while index >= 0:
        out.append(index)
        index = joints[index].parent
    return out


def _axis_rotation(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations by ``angles (M,)`` about the unit ``axis (3,)`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_axis(jm, kind: str) -> tuple[np.ndarray, bool]:
    if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return np.array(_AXES[kind[-1]]), True
    if kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return np.array(_AXES[kind[-1]]), False
    if kind == "JointModelRevoluteUnaligned":
        return np.asarray(jm.extract().axis, dtype=np.float64).copy(), True
    if kind == "JointModelPrismaticUnaligned":
        return np.asarray(jm.extract().axis, dtype=np.float64).copy(), False
    raise ValueError(f"joint type {kind} is not supported (revolute joints with limits and prismatic joints are; "
                     "a continuous joint needs limits in the URDF)")


def load_robot(config: RobotConfig | None = None, *, preset: str | None = None) -> Robot:
    """Build the :class:`Robot` of ``config`` (or of the named ``preset``).

    Raises:
        ValueError: The URDF does not parse or names a mesh that is not found, the tool frame is
            not in it, a joint has no velocity limit or no finite position limits, or the
            acceleration list does not match the arm's joints.
        RuntimeError: Pinocchio is not installed (the ``arm`` extra).
    """
    import pinocchio as pin

    if config is None and preset is None:
        raise ValueError("load_robot needs a config or a preset")
    config = (config or RobotConfig(preset=preset)).resolved()
    data_dir = robot_data_dir()
    urdf_text = _read_xml(config.urdf, "urdf", data_dir)
    srdf_text = _read_xml(config.srdf, "srdf", data_dir) if config.srdf else None
    with tempfile.TemporaryDirectory() as tmp:
        urdf_path = os.path.join(tmp, "robot.urdf")
        Path(urdf_path).write_text(urdf_text)
        try:
            arm = pin.buildModelFromUrdf(urdf_path)
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"urdf does not parse: {exc}") from None
        try:
            arm_geometry = pin.buildGeomFromUrdf(arm, urdf_path, pin.GeometryType.COLLISION,
                                                 package_dirs=[str(data_dir)] if data_dir else [])
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"urdf collision geometry could not be loaded: {exc}") from None
    if not arm.existFrame(config.tool_frame):
        raise ValueError(f"tool_frame {config.tool_frame!r} is not a frame of the urdf "
                         f"(frames: {[f.name for f in arm.frames][:20]})")
    world, world_geometry, base_frame = _world(config, pin)
    model, geometry = pin.appendModel(world, arm, world_geometry, arm_geometry, base_frame,
                                      pin.SE3(config.base.matrix()))
    tool = model.frames[model.getFrameId(config.tool_frame)]
    camera_placement = tool.placement * pin.SE3(config.mount.matrix())
    camera = model.addFrame(pin.Frame(CAMERA_FRAME, tool.parentJoint, camera_placement, pin.FrameType.OP_FRAME))
    _add_camera_body(geometry, model, tool.parentJoint, camera_placement, config, pin)
    limits = _limits(model, config)
    disabled = _disabled_pairs(srdf_text)
    digest = hashlib.sha256()
    for part in (urdf_text, srdf_text or "", config.model_dump_json(exclude={"urdf", "srdf", "preset"})):
        digest.update(part.encode())
    return Robot(config, model, geometry, limits, digest.hexdigest()[:16], int(camera), frozenset(disabled))


def _world(config: RobotConfig, pin):
    """The model the arm is appended to: the universe alone, or a prismatic rail joint."""
    world = pin.Model()
    geometry = pin.GeometryModel()
    if config.rail is None:
        return world, geometry, 0
    axis = np.asarray(config.rail.axis, dtype=np.float64)
    rail = config.rail
    joint = world.addJoint(0, pin.JointModelPrismaticUnaligned(axis / np.linalg.norm(axis)), pin.SE3.Identity(),
                           "rail", np.array([1e3]), np.array([rail.velocity]), np.array([rail.lower]),
                           np.array([rail.upper]))
    frame = world.addFrame(pin.Frame("rail_carriage", joint, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return world, geometry, frame


def _add_camera_body(geometry, model, joint: int, placement, config: RobotConfig, pin) -> None:
    import coal

    size = np.asarray(config.camera_size, dtype=np.float64)
    if size.min() <= 0:
        return
    # the body sits behind the optical centre (z is the optical axis)
    behind = placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.5 * size[2]]))
    box = coal.Box(size[0], size[1], size[2])
    obj = pin.GeometryObject("camera_body", joint, behind, box)
    geometry.addGeometryObject(obj)


def _limits(model, config: RobotConfig) -> JointLimits:
    names = tuple(model.names[i] for i in range(1, model.njoints))
    lower = np.asarray(model.lowerPositionLimit, dtype=np.float64).copy()
    upper = np.asarray(model.upperPositionLimit, dtype=np.float64).copy()
    velocity = np.asarray(model.velocityLimit, dtype=np.float64).copy()
    bad = [n for n, lo, hi in zip(names, lower, upper) if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi)]
    if bad:
        raise ValueError(f"joint limits missing: joints {bad} have no finite lower < upper position limits in the urdf")
    slow = [n for n, v in zip(names, velocity) if not (np.isfinite(v) and v > 0)]
    if slow:
        raise ValueError(f"joint limits missing: joints {slow} have no velocity limit in the urdf")
    arm = slice(1, None) if config.rail is not None else slice(None)
    velocity[arm] *= config.velocity_scale
    n_arm = len(names) - (1 if config.rail is not None else 0)
    acc = np.atleast_1d(np.asarray(config.acceleration, dtype=np.float64))
    if len(acc) == 1:
        acc = np.full(n_arm, acc[0])
    if len(acc) != n_arm:
        raise ValueError(f"acceleration has {len(acc)} values for an arm of {n_arm} joints")
    if config.rail is not None:
        acc = np.concatenate([[config.rail.acceleration], acc])
    return JointLimits(lower=lower, upper=upper, velocity=velocity, acceleration=acc, names=names)


def _read_xml(value: str, name: str, data_dir: Path | None) -> str:
    text = value.strip()
    if text.startswith("<"):
        return text
    if text.startswith("package://"):
        if data_dir is None:
            raise ValueError(f"{name} {value!r} names a package file but example-robot-data is not installed")
        path = data_dir / text[len("package://"):]
    else:
        path = Path(text)
    try:
        return path.read_text()
    except OSError as exc:
        raise ValueError(f"{name} file {value!r} could not be read: {exc.strerror}") from None


def _disabled_pairs(srdf_text: str | None) -> set[frozenset[str]]:
    if not srdf_text:
        return set()
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(srdf_text)
    except ET.ParseError as exc:
        raise ValueError(f"srdf does not parse: {exc}") from None
    return {frozenset((e.get("link1"), e.get("link2"))) for e in root.iter("disable_collisions")}

