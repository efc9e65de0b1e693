"""Joint-space timing: how long a robot arm takes to move between joint configurations.

A move from ``qa`` to ``qb`` is the straight line ``q(t) = qa + s(t) (qb - qa)`` in joint space,
from rest to rest, with ``s`` running from 0 to 1 on a trapezoidal velocity profile. Every joint
must respect its own velocity and acceleration limit, so with ``d = qb - qa`` the profile's peak
``ds/dt`` is ``V = min_j v_j / |d_j|`` and its peak ``d2s/dt2`` is ``A = min_j a_j / |d_j|`` (over
the joints that move). The time is then

* ``T = 1/V + V/A`` when the profile reaches ``V`` (``V^2 / A <= 1``: accelerate, cruise, brake),
* ``T = 2 sqrt(1/A)`` otherwise (a triangle: accelerate to half way, brake).

All joints start and stop together and the path stays the straight segment, which is what a
collision check of the segment (tpvp.arm.moves) assumes. The time is never shorter than the
slowest joint's own time-optimal trapezoid (:func:`joint_time`) and equals it when one joint limits
both ``V`` and ``A``.

Units: radians (metres for a prismatic joint such as a linear rail), rad/s, rad/s^2, seconds.
Nothing here knows of the robot model; the limits come from the URDF through tpvp.arm.robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["JointLimits", "joint_time", "move_time", "move_times", "sample_move", "via_time"]

#: Slack of :meth:`JointLimits.contains` (radians or metres), for IK solutions on a limit.
CONTAINS_TOLERANCE = 1e-9

#: Elements of the (m, k, n) difference array :func:`move_times` builds at once (rows are chunked).
_CHUNK_ELEMENTS = 1 << 22


@dataclass(frozen=True, eq=False)  # eq=False: fields are arrays, whose == is elementwise
class JointLimits:
    """Position, velocity and acceleration limits of the n joints of an arm.

    Attributes:
        lower: (n,) float64 lowest position of each joint, radians (metres for a prismatic joint).
        upper: (n,) float64 highest position, ``> lower``.
        velocity: (n,) float64 speed limit, rad/s (m/s), ``> 0``.
        acceleration: (n,) float64 acceleration limit, rad/s^2 (m/s^2), ``> 0``.
        names: The joints' names, in the same order (empty when unknown); used in messages.

    The arrays are converted to read-only float64 on construction.

    Raises:
        ValueError: Naming the field (and the joint) that is of the wrong shape, not finite,
            ``lower >= upper`` or a non-positive velocity or acceleration.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        fields = {}
        for field in ("lower", "upper", "velocity", "acceleration"):
            try:
                value = np.array(getattr(self, field), dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"JointLimits.{field} must be an (n,) array of numbers: {exc}") from None
            if value.ndim != 1 or value.size == 0:
                raise ValueError(f"JointLimits.{field} must have shape (n,) with n >= 1, got {value.shape}")
            fields[field] = value
        n = fields["lower"].size
        for field, value in fields.items():
            if value.shape != (n,):
                raise ValueError(f"JointLimits.{field} has shape {value.shape}; lower has ({n},)")
        names = tuple(str(name) for name in self.names)
        if names and len(names) != n:
            raise ValueError(f"JointLimits.names must name all {n} joints or none, got {len(names)} names")
        object.__setattr__(self, "names", names)
        for field, value in fields.items():
            bad = np.flatnonzero(~np.isfinite(value))
            if bad.size:
                raise ValueError(f"{self._where(field, bad[0])} must be finite, got {value[bad[0]]}")
        bad = np.flatnonzero(fields["lower"] >= fields["upper"])
        if bad.size:
            j = bad[0]
            raise ValueError(f"{self._where('lower', j)} must be < upper, got lower "
                             f"{fields['lower'][j]} >= upper {fields['upper'][j]}")
        for field in ("velocity", "acceleration"):
            bad = np.flatnonzero(fields[field] <= 0)
            if bad.size:
                raise ValueError(f"{self._where(field, bad[0])} must be > 0, got {fields[field][bad[0]]}")
        for field, value in fields.items():
            value.setflags(write=False)
            object.__setattr__(self, field, value)

    def _where(self, field: str, j: int) -> str:
        """``JointLimits.field[j]``, with the joint's name when known, for messages."""
        j = int(j)
        return f"JointLimits.{field}[{j}]" + (f" (joint {self.names[j]!r})" if self.names else "")

    @property
    def dof(self) -> int:
        """The number of joints n."""
        return int(self.lower.size)

    def contains(self, q: np.ndarray) -> np.ndarray:
        """Whether each configuration of ``q (..., n)`` lies within the position limits (to
        :data:`CONTAINS_TOLERANCE`); a bool array of shape ``(...)``, False where q is not finite."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise ValueError(f"q must have shape (..., {self.dof}), got {q.shape}")
        tol = CONTAINS_TOLERANCE
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)


def joint_time(d: float, v: float, a: float) -> float:
    """Time-optimal rest-to-rest move of one joint by ``d`` (rad or m) with speed limit ``v`` and
    acceleration limit ``a`` (> 0): ``|d|/v + v/a`` when it reaches ``v`` (``|d| >= v^2/a``),
    else ``2 sqrt(|d|/a)``; seconds."""
    d, v, a = abs(float(d)), float(v), float(a)
    if not (np.isfinite(d) and np.isfinite(v) and np.isfinite(a)):
        raise ValueError(f"joint_time needs finite d, v, a; got {d}, {v}, {a}")
    if v <= 0 or a <= 0:
        raise ValueError(f"joint_time needs v > 0 and a > 0; got v={v}, a={a}")
    if d >= v * v / a:
        return d / v + v / a
    return 2.0 * float(np.sqrt(d / a))


def move_time(qa: np.ndarray, qb: np.ndarray, limits: JointLimits) -> float:
    """Seconds of the synchronised straight move from ``qa (n,)`` to ``qb (n,)``, rest to rest
    (module docstring); 0 when ``qa == qb``."""
    qa = _configuration(qa, limits.dof, "qa")
    qb = _configuration(qb, limits.dof, "qb")
    d = np.abs(qb - qa)
    moving = d > 0
    if not moving.any():
        return 0.0
    peak_rate = float(np.min(limits.velocity[moving] / d[moving]))  # V, 1/s
    peak_accel = float(np.min(limits.acceleration[moving] / d[moving]))  # A, 1/s^2
    if peak_rate * peak_rate / peak_accel <= 1.0:
        return 1.0 / peak_rate + peak_rate / peak_accel
    return 2.0 * float(np.sqrt(1.0 / peak_accel))


def move_times(A: np.ndarray, B: np.ndarray, limits: JointLimits) -> np.ndarray:
    """Seconds of the moves from every row of ``A (m, n)`` to every row of ``B (k, n)``:
    ``(m, k)`` float64, elementwise equal to :func:`move_time`.

    With ``rv = 1/V = max_j |d_j| / v_j`` and ``ra = 1/A = max_j |d_j| / a_j`` the time is
    ``rv + ra / rv`` when ``rv^2 >= ra`` and ``2 sqrt(ra)`` otherwise (0 for no motion); rows of
    ``A`` are taken in chunks so that the (rows, k, n) difference array stays small.
    """
    A = _configurations(A, limits.dof, "A").reshape(-1, limits.dof)
    B = _configurations(B, limits.dof, "B").reshape(-1, limits.dof)
    out = np.empty((len(A), len(B)), dtype=np.float64)
    rows = max(1, _CHUNK_ELEMENTS // max(1, len(B) * limits.dof))
    inv_v, inv_a = 1.0 / limits.velocity, 1.0 / limits.acceleration
    for lo in range(0, len(A), rows):
        d = np.abs(B[None, :, :] - A[lo:lo + rows, None, :])  # (r, k, n)
        rv = np.max(d * inv_v, axis=-1)  # (r, k) seconds
        ra = np.max(d * inv_a, axis=-1)  # (r, k) seconds^2
        cruise = rv * rv >= ra
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cruise, rv + ra / np.where(rv > 0, rv, 1.0), 2.0 * np.sqrt(ra))
        out[lo:lo + rows] = t
    return out


def sample_move(qa: np.ndarray, qb: np.ndarray, limits: JointLimits, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The move of :func:`move_time` sampled every ``dt`` seconds, both ends included.

    Returns:
        ``times (p,)`` seconds from 0 to the move's time (the last step may be shorter than
        ``dt``) and ``q (p, n)`` the configurations at those times; ``p = 1`` for no motion.
    """
    qa = _configuration(qa, limits.dof, "qa")
    qb = _configuration(qb, limits.dof, "qb")
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt}")
    total = move_time(qa, qb, limits)
    if total == 0.0:
        return np.zeros(1), qa[None, :].copy()
    times = np.arange(0.0, total, dt)
    times = np.append(times[times < total - 1e-12], total)
    s = _profile(times, qb - qa, limits, total)
    return times, qa[None, :] + s[:, None] * (qb - qa)[None, :]


def via_time(waypoints: np.ndarray, limits: JointLimits) -> float:
    """Seconds of a path through ``waypoints (p, n)`` that stops at each one: the sum of the
    :func:`move_time` of consecutive pairs (0 for a single waypoint)."""
    w = _configurations(waypoints, limits.dof, "waypoints")
    if w.ndim != 2 or len(w) == 0:
        raise ValueError(f"waypoints must have shape (p, {limits.dof}) with p >= 1, got {w.shape}")
    if len(w) == 1:
        return 0.0
    d = np.abs(np.diff(w, axis=0))  # (p-1, n)
    rv = np.max(d / limits.velocity, axis=-1)
    ra = np.max(d / limits.acceleration, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rv * rv >= ra, rv + ra / np.where(rv > 0, rv, 1.0), 2.0 * np.sqrt(ra))
    return float(t.sum())


def _profile(t: np.ndarray, d: np.ndarray, limits: JointLimits, total: float) -> np.ndarray:
    """The path parameter ``s(t)`` in [0, 1] of the trapezoid of a move by ``d (n,)`` lasting
    ``total`` seconds, at times ``t (p,)``."""
    moving = np.abs(d) > 0
    peak_rate = float(np.min(limits.velocity[moving] / np.abs(d[moving])))
    peak_accel = float(np.min(limits.acceleration[moving] / np.abs(d[moving])))
    if peak_rate * peak_rate / peak_accel > 1.0:  # a triangle: the peak rate is never reached
        peak_rate = float(np.sqrt(peak_accel))
    ramp = peak_rate / peak_accel  # seconds of the acceleration (and of the braking) phase
    t = np.clip(t, 0.0, total)
    rising = 0.5 * peak_accel * t**2
    cruising = 0.5 * peak_accel * ramp**2 + peak_rate * (t - ramp)
    left = total - t
    braking = 1.0 - 0.5 * peak_accel * left**2
    s = np.where(t < ramp, rising, np.where(left < ramp, braking, cruising))
    return np.clip(s, 0.0, 1.0)


def _configuration(q, n: int, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be finite")
    return q


def _configurations(q, n: int, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be finite")
    return q
