"""Inverse kinematics of the camera pose, batched over a whole view space.

Two solvers, both vectorised over every target at once:

* **Analytic, for a UR arm** (``base`` and ``tool0`` frames of ROS-Industrial's convention, whose
  joint placements reduce to the UR's Denavit-Hartenberg parameters d1, a2, a3, d4, d5, d6): the
  closed-form solution of a 6R arm with three parallel middle axes (Hawkins, "Analytic inverse
  kinematics for the Universal Robots UR-5/UR-10 arms", 2013) gives up to 8 solutions per pose.
  The parameters are read off the URDF and accepted only where the closed-form forward kinematics
  matches Pinocchio's on sampled configurations (:func:`ur_chain`).
* **Numeric, for any other serial arm:** every target (a camera optical-frame pose, world
  frame) is solved from ``seeds`` starting
configurations at once by damped least squares (Levenberg-Marquardt) on the camera pose error,
``dq = J^T (J J^T + lambda^2 I)^-1 e`` with the 6-D error ``e`` = (position difference, rotation
vector of ``R_target R^T``) in the world frame and the Jacobian of :meth:`Robot._forward`. The seeds
are a fixed low-discrepancy sample of the joint box, so the 8 branches of a UR arm (shoulder
left/right, elbow up/down, wrist flipped or not) are found from different seeds; solutions are
wrapped by whole turns into each joint's central turn (:meth:`Robot.wrap`), kept when inside the
limits, and merged when within ``distinct_rad`` of each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tpvp.arm.robot import Robot

__all__ = ["IKConfig", "IKSolutions", "URChain", "solve_ik", "pose_error", "ur_chain"]


@dataclass(frozen=True)
class IKConfig:
    """Knobs of :func:`solve_ik`.

    Attributes:
        seeds: Starting configurations per target (a scrambled Sobol sample of the joint box,
            revolute joints within one turn of their centre).
        iterations: Most Levenberg-Marquardt steps.
        damping: lambda of the damped least squares, in the error's units (m and rad).
        max_step: Largest change of a joint in one step, rad (m for a rail).
        position_tolerance: Converged below this position error, metres.
        rotation_tolerance: Converged below this rotation error, rad.
        distinct_rad: Solutions closer than this in every joint are one solution.
    """

    seeds: int = 16
    iterations: int = 40
    damping: float = 1e-3
    max_step: float = 0.6
    position_tolerance: float = 1e-5
    rotation_tolerance: float = 1e-4
    distinct_rad: float = 1e-2


@dataclass(frozen=True)
class IKSolutions:
    """The solutions of each target.

    Attributes:
        configurations: One (k_i, nq) array per target, k_i >= 0, within the joint limits.
        converged_any: (T,) bool: some seed reached the pose (before the joint limits).
    """

    configurations: tuple[np.ndarray, ...]
    converged_any: np.ndarray


def pose_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(M, 6) error of poses ``current (M, 4, 4)`` towards ``target (M, 4, 4)``: position
    difference, then the rotation vector of ``R_target R_current^T`` (world frame)."""
    err = np.empty(current.shape[:-2] + (6,))
    err[..., :3] = target[..., :3, 3] - current[..., :3, 3]
    rel = target[..., :3, :3] @ np.swapaxes(current[..., :3, :3], -1, -2)
    err[..., 3:] = _log_rotation(rel)
    return err


def _log_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices ``r (M, 3, 3)`` (robust near 0 and pi)."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    sin = np.sin(angle)
    small = sin < 1e-6
    out = np.where(small[..., None], 0.5 * axis, axis * (angle / np.where(small, 1.0, 2 * sin))[..., None])
    near_pi = small & (cos < 0)
    if near_pi.any():  # axis from the symmetric part: R = 2 a a^T - I at pi
        sym = (r[near_pi] + np.eye(3)) / 2
        col = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        a = sym[np.arange(len(sym)), :, col]
        a /= np.linalg.norm(a, axis=-1, keepdims=True)
        out[near_pi] = a * np.pi
    return out


def _seeds(robot: Robot, n: int) -> np.ndarray:
    from scipy.stats import qmc

    lower, upper = robot.limits.lower, robot.limits.upper
    centre = 0.5 * (lower + upper)
    lo = np.maximum(lower, centre - np.pi)
    hi = np.minimum(upper, centre + np.pi)
    sample = qmc.Sobol(d=robot.nq, scramble=True, seed=0).random(max(2, int(2 ** np.ceil(np.log2(max(n, 2))))))[:n]
    return lo + sample * (hi - lo)


def solve_ik(robot: Robot, targets: np.ndarray, rail: np.ndarray | None = None,
             config: IKConfig | None = None) -> IKSolutions:
    """All distinct in-limit solutions found for each camera pose ``targets (T, 4, 4)`` (world
    frame), with the rail joint (where the robot has one) held at ``rail (T,)`` metres."""
    config = config or IKConfig()
    targets = np.asarray(targets, dtype=np.float64)
    if targets.ndim != 3 or targets.shape[1:] != (4, 4):
        raise ValueError(f"targets must have shape (T, 4, 4), got {targets.shape}")
    has_rail = robot.config.rail is not None
    if has_rail:
        rail = np.broadcast_to(np.asarray(0.0 if rail is None else rail, dtype=np.float64), (len(targets),))
    chain = ur_chain(robot)
    if chain is not None:
        q, ok = chain.solve(targets, rail if has_rail else None)
    else:
        q, ok = _numeric(robot, targets, rail if has_rail else None, config)
    n_t, s = ok.shape
    q = robot.wrap(q.reshape(n_t * s, robot.nq))
    inside = (ok.reshape(-1) & robot.limits.contains(q)).reshape(n_t, s)
    q = q.reshape(n_t, s, robot.nq)
    out = tuple(_distinct(q[t][inside[t]], config.distinct_rad) for t in range(n_t))
    return IKSolutions(out, ok.any(axis=1))


def _numeric(robot: Robot, targets: np.ndarray, rail: np.ndarray | None, config: IKConfig):
    """(T, S, nq) configurations from ``config.seeds`` seeds per target and (T, S) converged."""
    n_t, s = len(targets), config.seeds
    q = np.tile(_seeds(robot, s), (n_t, 1))  # (T*S, nq), target-major
    if rail is not None:
        q[:, 0] = np.repeat(rail, s)
    goal = np.repeat(targets, s, axis=0)
    active = np.ones(len(q), dtype=bool)
    eye = np.eye(6) * config.damping ** 2
    for _ in range(config.iterations):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        pose, jac = robot._forward(q[idx], jacobian=True)
        if rail is not None:
            jac[:, :, 0] = 0.0  # the rail stays where the caller put it
        err = pose_error(pose, goal[idx])
        done = _converged(err, config)
        active[idx[done]] = False
        work = ~done
        j, e = jac[work], err[work]
        step = np.einsum("mji,mj->mi", j, np.linalg.solve(j @ np.swapaxes(j, 1, 2) + eye, e[..., None])[..., 0])
        biggest = np.abs(step).max(axis=1, keepdims=True)
        step *= np.minimum(1.0, config.max_step / np.maximum(biggest, 1e-12))
        q[idx[work]] += step
    ok = _converged(pose_error(robot._forward(q)[0], goal), config)
    return q.reshape(n_t, s, robot.nq), ok.reshape(n_t, s)


def _converged(err: np.ndarray, config: IKConfig) -> np.ndarray:
    return (np.linalg.norm(err[:, :3], axis=1) < config.position_tolerance) & (
        np.linalg.norm(err[:, 3:], axis=1) < config.rotation_tolerance)


_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])


def _dh(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """(M, 4, 4) Denavit-Hartenberg transforms Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    out = np.zeros(theta.shape + (4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2], out[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2], out[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    out[..., 2, 1], out[..., 2, 2], out[..., 2, 3] = sa, ca, d
    out[..., 3, 3] = 1.0
    return out


def _inverse(t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


@dataclass(frozen=True)
class URChain:
    """A UR arm's closed form: DH ``params`` (d1, a2, a3, d4, d5, d6), the world pose of its
    ``base`` frame at rail 0 (4, 4), the camera in ``tool0`` (4, 4), the rail's world axis (or
    None) and the arm's first joint in ``q`` (1 with a rail)."""

    params: tuple[float, float, float, float, float, float]
    world_base: np.ndarray
    tool_camera: np.ndarray
    rail_axis: np.ndarray | None
    first: int

    def forward(self, q_arm: np.ndarray) -> np.ndarray:
        """(M, 4, 4) ``tool0`` in ``base`` of the DH model at arm angles ``q_arm (M, 6)``."""
        d1, a2, a3, d4, d5, d6 = self.params
        d, a = (d1, 0.0, 0.0, d4, d5, d6), (0.0, a2, a3, 0.0, 0.0, 0.0)
        out = np.broadcast_to(np.eye(4), (len(q_arm), 4, 4))
        for i in range(6):
            out = out @ _dh(q_arm[:, i], d[i], a[i], _ALPHA[i])
        return out

    def solve(self, camera: np.ndarray, rail: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(T, 8, nq) solutions of camera poses ``camera (T, 4, 4)`` and (T, 8) which exist."""
        base = np.broadcast_to(self.world_base, camera.shape).copy()
        if rail is not None:
            base[:, :3, 3] += rail[:, None] * self.rail_axis
        flange = _inverse(base) @ camera @ _inverse(self.tool_camera)
        arm = _closed_form(flange, self.params)  # (T, 8, 6)
        ok = np.isfinite(arm).all(axis=-1)
        q = np.zeros(arm.shape[:2] + (self.first + 6,))
        q[..., self.first:] = np.nan_to_num(arm)
        if rail is not None:
            q[..., 0] = rail[:, None]
        return q, ok


def _closed_form(t: np.ndarray, params) -> np.ndarray:
    """(M, 8, 6) joint angles (NaN where a branch does not exist) of flange poses ``t (M, 4, 4)``
    in the DH base; branches: shoulder (+-), wrist (+-), elbow (+-)."""
    d1, a2, a3, d4, d5, d6 = params
    out = np.full((len(t), 8, 6), np.nan)
    wrist = t[:, :3, 3] - d6 * t[:, :3, 2]  # origin of frame 5
    psi = np.arctan2(wrist[:, 1], wrist[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.arccos(d4 / np.hypot(wrist[:, 0], wrist[:, 1]))
    inv = _inverse(t)
    x60, y60 = inv[:, :3, 0], inv[:, :3, 1]
    k = 0
    for shoulder in (1.0, -1.0):
        t1 = psi + shoulder * phi + np.pi / 2
        c1, s1 = np.cos(t1), np.sin(t1)
        c5 = (t[:, 0, 3] * s1 - t[:, 1, 3] * c1 - d4) / d6
        no5 = ~(np.abs(c5) <= 1 + 1e-12)
        a5 = np.arccos(np.clip(c5, -1.0, 1.0))
        for wrist_sign in (1.0, -1.0):
            t5 = wrist_sign * a5
            s5 = np.sin(t5)
            singular = np.abs(s5) < 1e-9  # wrist singularity: theta6 is free, 0 is taken
            safe = np.where(singular, 1.0, s5)
            t6 = np.where(singular, 0.0, np.arctan2((-x60[:, 1] * s1 + y60[:, 1] * c1) / safe,
                                                    (x60[:, 0] * s1 - y60[:, 0] * c1) / safe))
            t14 = _inverse(_dh(t1, d1, 0.0, _ALPHA[0])) @ t @ _inverse(_dh(t5, d5, 0.0, _ALPHA[4])
                                                                       @ _dh(t6, d6, 0.0, _ALPHA[5]))
            px, py = t14[:, 0, 3], t14[:, 1, 3]
            c3 = (px ** 2 + py ** 2 - a2 ** 2 - a3 ** 2) / (2 * a2 * a3)
            no3 = ~(np.abs(c3) <= 1 + 1e-12)
            a3n = np.arccos(np.clip(c3, -1.0, 1.0))
            for elbow in (1.0, -1.0):
                t3 = elbow * a3n
                t2 = np.arctan2(py, px) - np.arctan2(a3 * np.sin(t3), a2 + a3 * np.cos(t3))
                t34 = _inverse(_dh(t2, 0.0, a2, 0.0) @ _dh(t3, 0.0, a3, 0.0)) @ t14
                t4 = np.arctan2(t34[:, 1, 0], t34[:, 0, 0])
                sol = np.stack([t1, t2, t3, t4, t5, t6], axis=1)
                sol[no5 | no3 | ~np.isfinite(phi)] = np.nan
                out[:, k] = sol
                k += 1
    return out


def ur_chain(robot: Robot) -> URChain | None:
    """The closed form of ``robot`` when it is a UR arm with ``base`` and ``tool0`` frames whose
    DH model reproduces Pinocchio's kinematics within 1e-9 m on 16 sampled configurations, else
    None (the numeric solver is used). Cached on the robot."""
    cached = robot.__dict__.get("_ur_chain", False)
    if cached is not False:
        return cached
    robot.__dict__["_ur_chain"] = chain = _fit_ur(robot)
    return chain


def _fit_ur(robot: Robot) -> URChain | None:
    import pinocchio as pin

    model = robot.model
    first = 1 if robot.config.rail is not None else 0
    if model.nq != first + 6 or not (model.existFrame("base") and model.existFrame("tool0")):
        return None
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(model.nq))
    world_base = data.oMf[model.getFrameId("base")].homogeneous.copy()
    place = [model.jointPlacements[i + first + 1].translation for i in range(6)]
    shoulder = np.linalg.solve(world_base, data.oMi[first + 1].homogeneous)[:3, 3]  # the first joint in base
    tool = model.frames[model.getFrameId("tool0")]
    params = (float(shoulder[2]), -float(place[2][2]), -float(place[3][2]),
              float(place[1][1] + place[2][1] + place[4][1]), float(place[5][2]), float(tool.placement.translation[1]))
    if abs(params[4]) < 1e-6 or abs(params[5]) < 1e-6 or abs(params[1] * params[2]) < 1e-9:
        return None
    tool = data.oMf[model.getFrameId("tool0")].homogeneous
    tool_camera = np.linalg.inv(tool) @ data.oMf[robot.camera_frame].homogeneous
    axis = None
    if first:
        axis = np.asarray(robot.config.rail.axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
    chain = URChain(params, world_base, tool_camera, axis, first)
    sample = np.random.default_rng(0).uniform(-np.pi, np.pi, (16, 6))
    base_id, tool_id = model.getFrameId("base"), model.getFrameId("tool0")
    for q_arm, dh in zip(sample, chain.forward(sample)):
        q = np.concatenate([np.zeros(first), q_arm])
        pin.framesForwardKinematics(model, data, q)
        own = np.linalg.inv(data.oMf[base_id].homogeneous) @ data.oMf[tool_id].homogeneous
        if np.abs(own - dh).max() > 1e-9:
            return None
    return chain


def _distinct(q: np.ndarray, tolerance: float) -> np.ndarray:
    """The rows of ``q (k, nq)`` with later near-copies (all joints within ``tolerance``) dropped."""
    keep: list[int] = []
    for i in range(len(q)):
        if all(np.abs(q[i] - q[k]).max() > tolerance for k in keep):
            keep.append(i)
    return q[keep]
