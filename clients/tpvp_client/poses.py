"""Pose conventions robot code lives in, without a ROS dependency.

A pose here is the camera's pose in the plant's world frame (metres, z up): a position and a
unit quaternion in ROS order ``(qx, qy, qz, qw)`` (``geometry_msgs/Pose``) whose rotation maps
camera-frame vectors to world-frame vectors. The camera frame is the optical frame of ROS REP 103:
x right, y down, z forward (the optical axis), as in :class:`tpvp.viewspace.View`.

- :func:`pose_to_matrix` / :func:`matrix_to_pose`: ``(x, y, z, qx, qy, qz, qw)`` <-> 4x4
  homogeneous ``T_world_camera``.
- :func:`quaternion_to_matrix` / :func:`matrix_to_quaternion`: the rotation part alone.
- :func:`view_pose`: a ``View`` (or the SDK's ``ViewPose``) as the 7-tuple.
- :func:`look_at_pose`: the pose of a camera at ``position`` looking at ``target``.

Beware: open3d's helpers take quaternions as ``(w, x, y, z)`` and the PCD ``VIEWPOINT`` header
is ``tx ty tz qw qx qy qz``; everything in this SDK is ``x, y, z, w``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = [
    "Pose7",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "pose_to_matrix",
    "matrix_to_pose",
    "view_pose",
    "look_at_pose",
]

Pose7 = tuple[float, float, float, float, float, float, float]
"""``(x, y, z, qx, qy, qz, qw)``: position in metres and a unit quaternion, ROS order."""

_ORTHO_TOL = 1e-6
#: A quaternion whose norm is within this of 1 (float noise) is normalised; any other is refused:
#: the service's rule (``tpvp.viewspace.QUATERNION_TOLERANCE``, 422 ``invalid_orientation``).
QUATERNION_TOLERANCE = 1e-3


def quaternion_to_matrix(quaternion: Sequence[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion.

    Args:
        quaternion: (4,) ``(qx, qy, qz, qw)``, a unit quaternion: a norm within
            :data:`QUATERNION_TOLERANCE` of 1 is normalised here, any other (zero, or such as
            ``(0, 0, 0, 2)``) raises ValueError with the norm, as the service refuses it.

    Returns:
        (3, 3) float64 rotation matrix (camera -> world for a camera pose).
    """
    q = np.asarray(quaternion, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers (qx, qy, qz, qw), got {q!r}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"quaternion must be a unit quaternion (qx, qy, qz, qw); its norm is {norm:.6g} "
                         f"(accepted: within {QUATERNION_TOLERANCE:g} of 1, then normalised)")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Quaternion ``(qx, qy, qz, qw)`` of a rotation matrix, with ``qw >= 0``.

    Args:
        rotation: (3, 3) proper rotation matrix (orthonormal, determinant +1, to 1e-6).

    Returns:
        (4,) float64 unit quaternion.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
    if not np.allclose(r @ r.T, np.eye(3), atol=_ORTHO_TOL) or np.linalg.det(r) < 0:
        raise ValueError("rotation must be orthonormal with determinant +1")
    # Shepperd's method: branch on the largest of (trace, diagonal) for numerical stability.
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > max(r[0, 0], r[1, 1], r[2, 2]):
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    out = np.asarray(q, dtype=np.float64)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def pose_to_matrix(pose: Sequence[float] | np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix ``T_world_camera`` of a ROS-style pose.

    Args:
        pose: (7,) ``(x, y, z, qx, qy, qz, qw)``, position in metres.

    Returns:
        (4, 4) float64; ``T[:3, :3]`` rotation, ``T[:3, 3]`` position.
    """
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (7,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be 7 finite numbers (x, y, z, qx, qy, qz, qw), got {p!r}")
    t = np.eye(4)
    t[:3, :3] = quaternion_to_matrix(p[3:])
    t[:3, 3] = p[:3]
    return t


def matrix_to_pose(matrix: np.ndarray) -> Pose7:
    """ROS-style pose ``(x, y, z, qx, qy, qz, qw)`` of a 4x4 rigid transform.

    Args:
        matrix: (4, 4) homogeneous rigid transform (last row ``0 0 0 1``).
    """
    t = np.asarray(matrix, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"matrix must be a finite 4x4 matrix, got shape {t.shape}")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=_ORTHO_TOL):
        raise ValueError("matrix must be rigid: its last row must be 0 0 0 1")
    q = matrix_to_quaternion(t[:3, :3])
    return (float(t[0, 3]), float(t[1, 3]), float(t[2, 3]), *(float(v) for v in q))  # type: ignore[return-value]


def view_pose(view: Any) -> Pose7:
    """``(x, y, z, qx, qy, qz, qw)`` of anything with ``position`` (3,) and ``orientation`` (4,)
    attributes: a :class:`tpvp.viewspace.View` or the SDK's :class:`~tpvp_client.models.ViewPose`."""
    position = np.asarray(view.position, dtype=np.float64).reshape(3)
    orientation = np.asarray(view.orientation, dtype=np.float64).reshape(4)
    return (*(float(v) for v in position), *(float(v) for v in orientation))  # type: ignore[return-value]


def look_at_pose(
    position: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    *,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
) -> Pose7:
    """Pose of a camera at ``position`` whose optical axis (z) points at ``target``.

    The image's x axis is kept horizontal (``x = normalise(z_cam x up)``) and its y axis points
    downwards in the world (``y = z_cam x x_cam``), so a camera on a view sphere sees the plant
    upright; the same roll as :func:`tpvp.viewspace.look_at`. Looking straight along ``up``,
    world y takes the role of ``up`` (from above: image x is world +x, image y world -y).

    Args:
        position: (3,) camera centre, metres.
        target: (3,) point the camera looks at, metres.
        up: (3,) world up direction.
    """
    c = np.asarray(position, dtype=np.float64).reshape(3)
    forward = np.asarray(target, dtype=np.float64).reshape(3) - c
    dist = float(np.linalg.norm(forward))
    if dist < 1e-9:
        raise ValueError("position must differ from target")
    z = forward / dist
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    q = matrix_to_quaternion(np.column_stack([x, y, z]))
    return (*(float(v) for v in c), *(float(v) for v in q))  # type: ignore[return-value]
