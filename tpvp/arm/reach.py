"""Which candidate views the arm can take, with which joint configurations, and why not.

For every view of a view space (:func:`reachability`):

1. **Targets.** The view's camera pose turned about its optical axis by each of
   ``rolls_deg`` (the planner's camera sees the plant the same at any roll), and with a rail, at
   the rail positions ``rail_offsets`` around the view's own place along the rail.
2. **Inverse kinematics** of every target at once (:func:`tpvp.arm.ik.solve_ik`), solutions inside
   the joint limits.
3. **Collisions**: no self collision and the margin kept from the table, the pot and the plant.
4. **Line of sight**: the arm's bodies out of the camera's view of the plant (checked first, for
   every solution at once, as it is the cheaper test; a view's reason counts it last).

A view with a solution through all four is reachable, with up to ``max_solutions`` of its
solutions chosen far apart in joint space (the route chooses among them). Any other view gets the
reason of the furthest step one of its solutions passed: ``no_ik`` (out of reach), ``joint_limits``,
``self_collision``, ``environment_collision``, ``line_of_sight``. Results are cached per robot,
environment, view space and options (:func:`reachability` with ``cache=True``).
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tpvp.arm.environment import CollisionChecker
from tpvp.arm.ik import IKConfig, solve_ik
from tpvp.arm.robot import Robot, pose_matrix

__all__ = ["REASONS", "ReachConfig", "Reachability", "ViewReach", "reachability"]

#: Why a view is not reachable, in pipeline order.
REASONS = ("no_ik", "joint_limits", "self_collision", "environment_collision", "line_of_sight")

_CACHE: OrderedDict[str, "Reachability"] = OrderedDict()
_CACHE_SIZE = 8


class ReachConfig(BaseModel):
    """Options of :func:`reachability`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rolls_deg: tuple[float, ...] = Field((0.0, 90.0, 180.0, 270.0), min_length=1, max_length=12,
                                         description="Camera rolls about the optical axis tried per view, degrees.")
    rail_offsets: tuple[float, ...] = Field((-0.3, -0.15, 0.0, 0.15, 0.3), min_length=1, max_length=12,
                                            description="Rail positions tried around each view's, metres.")
    max_solutions: int = Field(8, ge=1, le=64, description="Configurations kept per reachable view.")
    line_of_sight: bool = Field(True, description="Refuse configurations with the arm in the camera's view.")


@dataclass(frozen=True)
class ViewReach:
    """One view: ``reason`` None when reachable, and its kept ``configurations (k, nq)`` (k = 0
    when not reachable)."""

    view_id: str
    reason: str | None
    configurations: np.ndarray

    @property
    def reachable(self) -> bool:
        return self.reason is None


@dataclass(frozen=True)
class Reachability:
    """The views of a view space as the arm reaches them.

    Attributes:
        views: One :class:`ViewReach` per view, in the view space's order.
        ik_seconds / check_seconds: Wall time of the inverse kinematics and of the line-of-sight
            and collision checks.
        collision_checks: Configurations collision-checked.
        key: The cache key (robot, environment, view space, options).
    """

    views: tuple[ViewReach, ...]
    ik_seconds: float
    check_seconds: float
    collision_checks: int
    key: str
    cached: bool = False

    @property
    def reachable_ids(self) -> list[str]:
        return [v.view_id for v in self.views if v.reachable]

    @property
    def unreachable(self) -> dict[str, str]:
        """``{view id: reason}`` of the views the arm cannot take."""
        return {v.view_id: v.reason for v in self.views if not v.reachable}

    def configurations(self, view_id: str) -> np.ndarray:
        for v in self.views:
            if v.view_id == view_id:
                return v.configurations
        raise KeyError(view_id)

    def counts(self) -> dict[str, int]:
        """Views per outcome: ``reachable`` and each reason."""
        out = {"reachable": 0, **{r: 0 for r in REASONS}}
        for v in self.views:
            out[v.reason or "reachable"] += 1
        return out

    def summary(self) -> dict:
        """JSON-ready: counts, seconds and the unreachable views with their reasons."""
        return {"counts": self.counts(), "ik_seconds": self.ik_seconds, "check_seconds": self.check_seconds,
                "collision_checks": self.collision_checks, "cached": self.cached, "unreachable": self.unreachable}


def reachability(robot: Robot, checker: CollisionChecker, views, *, target, radius: float,
                 config: ReachConfig | None = None, cache: bool = True) -> Reachability:
    """Reachability of every view of ``views`` (a ViewSpace or a sequence of Views) for ``robot``
    in ``checker``'s environment; ``target (3,)`` and ``radius`` metres are the plant's bounding
    sphere (the line of sight's). See the module."""
    config = config or ReachConfig()
    views = list(views)
    target = np.asarray(target, dtype=np.float64).reshape(3)
    key = _key(robot, checker, views, target, radius, config)
    if cache and key in _CACHE:
        _CACHE.move_to_end(key)
        hit = _CACHE[key]
        return Reachability(hit.views, hit.ik_seconds, hit.check_seconds, hit.collision_checks, key, cached=True)
    t0 = time.perf_counter()
    poses, owner = _targets(robot, views, config)
    rail = poses[1]
    solutions = solve_ik(robot, poses[0], rail=rail, config=IKConfig())
    t1 = time.perf_counter()
    checks_before = checker.checks
    per_view = []
    for i in range(len(views)):
        mine = np.flatnonzero(owner == i)
        found = [solutions.configurations[k] for k in mine]
        per_view.append((np.vstack(found) if found else np.zeros((0, robot.nq)),
                         bool(solutions.converged_any[mine].any())))
    everything = np.vstack([q for q, _ in per_view])
    blocked = (checker.sight_blocked(everything, target, radius) if config.line_of_sight and len(everything)
               else np.zeros(len(everything), dtype=bool))
    bounds = np.cumsum([0] + [len(q) for q, _ in per_view])
    out = [_judge(view.id, q, converged, ~blocked[bounds[i]:bounds[i + 1]], checker, config)
           for i, (view, (q, converged)) in enumerate(zip(views, per_view))]
    t2 = time.perf_counter()
    result = Reachability(tuple(out), t1 - t0, t2 - t1, checker.checks - checks_before, key)
    if cache:
        _CACHE[key] = result
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return result


def _targets(robot: Robot, views, config: ReachConfig):
    """((T, 4, 4) camera poses, (T,) rail positions or None) and (T,) the view of each."""
    rolls = [np.deg2rad(r) for r in config.rolls_deg]
    turn = np.stack([pose_matrix((0, 0, 0), (0.0, 0.0, np.sin(r / 2), np.cos(r / 2))) for r in rolls])
    base = np.stack([pose_matrix(v.position, v.orientation) for v in views])  # (V, 4, 4)
    poses = base[:, None] @ turn[None]  # (V, R, 4, 4)
    n_v, n_r = poses.shape[:2]
    rail = robot.config.rail
    if rail is None:
        return (poses.reshape(-1, 4, 4), None), np.repeat(np.arange(n_v), n_r)
    axis = np.asarray(rail.axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    along = (np.array([v.position for v in views]) - np.asarray(robot.config.base.position)) @ axis  # (V,)
    offsets = np.asarray(config.rail_offsets, dtype=np.float64)
    s = np.clip(along[:, None] + offsets[None], rail.lower, rail.upper)  # (V, K)
    n_k = s.shape[1]
    poses = np.repeat(poses[:, :, None], n_k, axis=2)  # (V, R, K, 4, 4)
    s = np.broadcast_to(s[:, None, :], (n_v, n_r, n_k))
    return (poses.reshape(-1, 4, 4), s.reshape(-1)), np.repeat(np.arange(n_v), n_r * n_k)


def _judge(view_id: str, q: np.ndarray, converged: bool, clear: np.ndarray, checker: CollisionChecker,
           config: ReachConfig) -> ViewReach:
    """The outcome of one view from its in-limit solutions ``q`` (``clear``: line of sight free)."""
    empty = np.zeros((0, q.shape[1]))
    if len(q) == 0:
        return ViewReach(view_id, "joint_limits" if converged else "no_ik", empty)
    # far-apart solutions first, checked a few at a time until enough are collision free
    order = _spread_order(q[clear])
    good: list[np.ndarray] = []
    for start in range(0, len(order), config.max_solutions):
        chunk = q[clear][order[start:start + config.max_solutions]]
        good.extend(chunk[checker.valid(chunk)])
        if len(good) >= config.max_solutions:
            break
    if good:
        return ViewReach(view_id, None, np.array(good[: config.max_solutions]))
    # not reachable: the furthest step any solution passed
    if not clear.all() and checker.valid(q[~clear]).any():
        return ViewReach(view_id, "line_of_sight", empty)
    if any(not checker.self_collides(row) for row in q):
        return ViewReach(view_id, "environment_collision", empty)
    return ViewReach(view_id, "self_collision", empty)


def _spread_order(q: np.ndarray) -> np.ndarray:
    """Indices of all rows of ``q (k, nq)``, each next the farthest (max-norm) from those before
    it, starting from the first."""
    if len(q) == 0:
        return np.zeros(0, dtype=np.int64)
    order = [0]
    dist = np.abs(q - q[0]).max(axis=1)
    dist[0] = -1.0
    for _ in range(len(q) - 1):
        nxt = int(np.argmax(dist))
        order.append(nxt)
        dist = np.minimum(dist, np.abs(q - q[nxt]).max(axis=1))
        dist[order] = -1.0
    return np.asarray(order)


def _key(robot: Robot, checker: CollisionChecker, views, target, radius, config: ReachConfig) -> str:
    digest = hashlib.sha256()
    digest.update(f"{robot.fingerprint}|{checker.environment.fingerprint}|{config.model_dump_json()}".encode())
    digest.update(np.asarray(target, dtype=np.float64).tobytes() + np.float64(radius).tobytes())
    for v in views:
        digest.update(v.id.encode() + v.position.tobytes() + v.orientation.tobytes())
    return digest.hexdigest()[:24]
