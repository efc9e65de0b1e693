"""What the arm must not touch, and the collision checks of a configuration (coal through Pinocchio).

An :class:`Environment` is the table top (a slab under ``table_z``), the pot (a cylinder), and
point clouds to keep away from (the plant's prior, the other plants of a row), each turned into
an octree of ``obstacle_resolution`` cells and checked with a ``margin`` of clearance.
:class:`CollisionChecker` joins it to a :class:`~tpvp.arm.robot.Robot`'s collision geometry:

* **self** pairs: every pair of the arm's bodies (the base link's included) on different joints,
  less the SRDF's ``disable_collisions`` pairs and the pairs of bodies on adjacent joints
  (touching by design);
* **environment** pairs: every moving body against every obstacle (the base link, which stands on
  the table, against none; on a rail, it rides the table top and is checked against all but it);
* **line of sight**: a cone from 2 cm in front of the camera to the plant's bounding sphere,
  against every moving body but the camera's own joint (the camera body and the flange behind it).

A configuration is valid when no self or environment pair collides and it is inside the joint
limits (:meth:`CollisionChecker.valid`, vectorised over configurations for the moves' checks).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from tpvp.arm.robot import Robot

__all__ = ["CollisionChecker", "Environment", "Pot"]

#: The line-of-sight cone starts this far in front of the optical centre (the lens housing).
_LOS_START = 0.02


@dataclass(frozen=True)
class Pot:
    """A cylinder standing on the table: axis through ``center (x, y)``, from ``bottom`` to
    ``bottom + height`` metres, of ``radius`` metres."""

    center: tuple[float, float]
    bottom: float
    height: float
    radius: float

    def __post_init__(self) -> None:
        if not (self.height > 0 and self.radius > 0):
            raise ValueError(f"pot height and radius must be > 0, got {self.height}, {self.radius}")


@dataclass(frozen=True, eq=False)
class Environment:
    """The world around the arm (metres, world frame).

    Attributes:
        table_z: Height of the table top (None: no table).
        table_center: (x, y) centre of the table top; ``table_size`` its (x, y) edges.
        pot: The plant's pot, or None.
        obstacles: Point clouds (N_i, 3) the arm keeps ``margin`` away from (the plant's prior
            inflated by the margin, the other plants of a row).
        margin: Clearance to the obstacle clouds, metres.
        obstacle_resolution: Octree cell edge of the obstacle clouds, metres.
    """

    table_z: float | None = None
    table_center: tuple[float, float] = (0.0, 0.0)
    table_size: tuple[float, float] = (2.0, 2.0)
    pot: Pot | None = None
    obstacles: tuple[np.ndarray, ...] = ()
    margin: float = 0.02
    obstacle_resolution: float = 0.01
    _fingerprint: str = field(default="", repr=False)

    def __post_init__(self) -> None:
        clouds = []
        for i, cloud in enumerate(self.obstacles):
            pts = np.asarray(cloud, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
                raise ValueError(f"obstacles[{i}] must be a finite (N, 3) array, got shape {pts.shape}")
            clouds.append(pts)
        object.__setattr__(self, "obstacles", tuple(clouds))
        if not self.margin >= 0:
            raise ValueError(f"margin must be >= 0, got {self.margin}")
        if not self.obstacle_resolution > 0:
            raise ValueError(f"obstacle_resolution must be > 0, got {self.obstacle_resolution}")
        digest = hashlib.sha256(repr((self.table_z, self.table_center, self.table_size, self.pot, self.margin,
                                      self.obstacle_resolution)).encode())
        for pts in clouds:
            digest.update(np.ascontiguousarray(pts).tobytes())
        object.__setattr__(self, "_fingerprint", digest.hexdigest()[:16])

    @property
    def fingerprint(self) -> str:
        """A hash of everything in the environment."""
        return self._fingerprint


class CollisionChecker:
    """Collision checks of ``robot`` in ``environment`` (see the module)."""

    def __init__(self, robot: Robot, environment: Environment) -> None:
        import coal
        import pinocchio as pin

        self.robot, self.environment = robot, environment
        self._pin, self._coal = pin, coal
        model = robot.model
        geometry = robot.geometry.copy()
        bodies = list(range(len(geometry.geometryObjects)))  # the robot's own, the base link included
        moving = [i for i in bodies if geometry.geometryObjects[i].parentJoint != 0]
        obstacles = self._add_obstacles(geometry, environment, pin, coal)
        rail = 1 if robot.config.rail is not None else 0
        geometry.removeAllCollisionPairs()
        self_pairs, env_pairs = [], []
        objects = geometry.geometryObjects
        for a_pos, a in enumerate(bodies):
            for b in bodies[a_pos + 1:]:
                ja, jb = objects[a].parentJoint, objects[b].parentJoint
                if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
                    continue
                if frozenset((_link(objects[a].name), _link(objects[b].name))) in robot.disabled_pairs:
                    continue
                self_pairs.append((a, b))
        table = geometry.getGeometryId("table") if environment.table_z is not None else -1
        for body in moving:
            for obstacle, margin in obstacles:
                if obstacle == table and objects[body].parentJoint <= rail:
                    continue  # the base rides the rail on the table top
                env_pairs.append((body, obstacle, margin))
        for a, b in self_pairs:
            geometry.addCollisionPair(pin.CollisionPair(a, b))
        for a, b, _ in env_pairs:
            geometry.addCollisionPair(pin.CollisionPair(a, b))
        self.geometry = geometry
        self.n_self = len(self_pairs)
        self._data = model.createData()

        def with_margins():
            data = pin.GeometryData(geometry)
            for k, (_, _, margin) in enumerate(env_pairs):
                data.collisionRequests[self.n_self + k].security_margin = margin
            return data

        self._gdata, self._env_data = with_margins(), with_margins()
        self._self_data = pin.GeometryData(geometry)
        for k in range(len(geometry.collisionPairs)):  # each check with only its own pairs
            (self._env_data if k < self.n_self else self._self_data).deactivateCollisionPair(k)
        camera_joint = model.frames[robot.camera_frame].parentJoint
        self._los_bodies = [i for i in moving if objects[i].parentJoint not in (0, camera_joint)]
        self.checks = 0

    @staticmethod
    def _add_obstacles(geometry, env: Environment, pin, coal) -> list[tuple[int, float]]:
        out = []
        if env.table_z is not None:
            thickness = 0.05
            box = coal.Box(env.table_size[0], env.table_size[1], thickness)
            place = pin.SE3(np.eye(3), np.array([env.table_center[0], env.table_center[1],
                                                 env.table_z - 0.5 * thickness - 1e-4]))
            out.append((geometry.addGeometryObject(pin.GeometryObject("table", 0, place, box)), 0.0))
        if env.pot is not None:
            pot = env.pot
            place = pin.SE3(np.eye(3), np.array([pot.center[0], pot.center[1], pot.bottom + 0.5 * pot.height]))
            cyl = coal.Cylinder(pot.radius, pot.height)
            out.append((geometry.addGeometryObject(pin.GeometryObject("pot", 0, place, cyl)), env.margin))
        for i, cloud in enumerate(env.obstacles):
            if len(cloud) == 0:
                continue
            tree = coal.makeOctree(np.ascontiguousarray(cloud), env.obstacle_resolution)
            obj = pin.GeometryObject(f"obstacle_{i}", 0, pin.SE3.Identity(), tree)
            out.append((geometry.addGeometryObject(obj), env.margin))
        return out

    def _collides(self, gdata, q: np.ndarray) -> bool:
        self.checks += 1
        return bool(self._pin.computeCollisions(self.robot.model, self._data, self.geometry, gdata, q, True))

    def self_collides(self, q: np.ndarray) -> bool:
        """True when two of the arm's own bodies touch at ``q (nq,)``."""
        return self._collides(self._self_data, np.asarray(q, dtype=np.float64))

    def environment_collides(self, q: np.ndarray) -> bool:
        """True when a moving body comes within the margin of the table, pot or obstacles."""
        return self._collides(self._env_data, np.asarray(q, dtype=np.float64))

    def valid(self, q: np.ndarray) -> np.ndarray:
        """(m,) True for the configurations ``q (m, nq)`` inside the limits with no collision."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        inside = self.robot.limits.contains(q)
        return np.array([bool(ok) and not self._collides(self._gdata, row) for row, ok in zip(q, inside)])

    def sight_blocked(self, q: np.ndarray, target: np.ndarray, radius: float) -> np.ndarray:
        """(M,) True where a body of the arm (the camera's own joint's bodies excepted) cuts the
        view of the sphere of ``radius`` metres around ``target (3,)`` from the camera at ``q (M,
        nq)``: the arm is in the picture. The view is 7 rays from 2 cm in front of the camera to
        the sphere's centre and 6 points of its rim; each body is its bounding capsule."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if not self._capsules:
            return np.zeros(len(q), dtype=bool)
        frames = self.robot.joint_poses(q)
        camera = self.robot.camera_poses(q)[:, :3, 3]  # (M, 3)
        axis = np.asarray(target, dtype=np.float64) - camera
        dist = np.linalg.norm(axis, axis=1, keepdims=True)
        axis = axis / np.maximum(dist, 1e-12)
        start = camera + _LOS_START * axis
        ends = _rim(np.asarray(target, dtype=np.float64), axis, radius)  # (M, R, 3)
        blocked = np.zeros(len(q), dtype=bool)
        for joint, a, b, r in self._capsules:
            pose = frames[joint - 1]
            pa = pose[:, :3, :3] @ a + pose[:, :3, 3]
            pb = pose[:, :3, :3] @ b + pose[:, :3, 3]
            d = _segment_distance(start[:, None], ends, pa[:, None], pb[:, None])
            blocked |= (d < r).any(axis=1)
        return blocked

    @property
    def _capsules(self) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
        cached = self.__dict__.get("_capsule_cache")
        if cached is None:
            objects = self.geometry.geometryObjects
            cached = [(objects[i].parentJoint, *_capsule(objects[i])) for i in self._los_bodies]
            self.__dict__["_capsule_cache"] = cached
        return cached


def _rim(target: np.ndarray, axis: np.ndarray, radius: float) -> np.ndarray:
    """(M, 7, 3): ``target`` and 6 points at ``radius`` around it, perpendicular to ``axis (M, 3)``."""
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axis, u)
    angles = np.arange(6) * np.pi / 3
    rim = target + radius * (np.cos(angles)[None, :, None] * u[:, None] + np.sin(angles)[None, :, None] * v[:, None])
    return np.concatenate([np.broadcast_to(target, (len(axis), 1, 3)), rim], axis=1)


def _segment_distance(p1, q1, p2, q2) -> np.ndarray:
    """Closest distance between segments [p1, q1] and [p2, q2] (broadcast over leading axes)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    denom = a * e - b * b
    s = np.where(denom > 1e-12, np.clip((b * f - c * e) / np.where(denom > 1e-12, denom, 1.0), 0, 1), 0.0)
    t = (b * s + f) / np.where(e > 1e-12, e, 1.0)
    t_clamped = np.clip(t, 0, 1)
    s = np.where(t < 0, np.clip(-c / np.where(a > 1e-12, a, 1.0), 0, 1),
                 np.where(t > 1, np.clip((b - c) / np.where(a > 1e-12, a, 1.0), 0, 1), s))
    closest = (p1 + s[..., None] * d1) - (p2 + t_clamped[..., None] * d2)
    return np.linalg.norm(closest, axis=-1)


def _capsule(obj) -> tuple[np.ndarray, np.ndarray, float]:
    """The bounding capsule (ends (3,), (3,) in the joint frame, radius) of a body's geometry:
    its points' principal axis, spanning them, with the largest distance of a point to it."""
    geom = obj.geometry
    if hasattr(geom, "vertices"):
        pts = np.asarray(geom.vertices(), dtype=np.float64)
    elif hasattr(geom, "halfSide"):
        h = np.asarray(geom.halfSide, dtype=np.float64)
        pts = np.array([[x, y, z] for x in (-h[0], h[0]) for y in (-h[1], h[1]) for z in (-h[2], h[2])])
    else:  # a primitive of another kind: its bounding box
        geom.computeLocalAABB()
        box = geom.aabb_local
        lo, hi = np.asarray(box.min_), np.asarray(box.max_)
        pts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    place = obj.placement.homogeneous
    pts = pts @ place[:3, :3].T + place[:3, 3]
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    u = vt[0]
    t = (pts - centre) @ u
    a, b = centre + t.min() * u, centre + t.max() * u
    radius = float(_segment_distance(pts, pts, a, b).max())
    return a, b, radius


def _rotation_to(z: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is the unit vector ``z``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _link(geometry_name: str) -> str:
    """URDF link of a Pinocchio collision object (``<link>_<k>``)."""
    head, _, tail = geometry_name.rpartition("_")
    return head if tail.isdigit() else geometry_name
