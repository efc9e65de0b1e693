"""Camera poses: :class:`View`, :class:`ViewSpace` and the rotations between frames.

A :class:`View` is a stable string id and a camera pose in the world frame (metres, z up):
``position`` (3,) and ``orientation`` as a unit quaternion **(x, y, z, w)** (the ROS
``geometry_msgs/Quaternion`` order) of the camera *optical* frame: z forward (the optical axis),
x right, y down (ROS REP 103).

Roll convention of :func:`look_at`: the optical axis points at the target; the image x axis is
horizontal (perpendicular to world z, ``x = normalise(z_cam x z_world)``) and the image y axis
points downward in the world (``y = z_cam x x_cam``). When the optical axis is vertical (within
1e-9), world y takes the role of world z (``x = normalise(z_cam x y_world)``): looking straight
down, image x is world +x and image y is world -y. The camera model is rotationally symmetric enough around the
plant that roll does not change what a view sees (the plant fits the frustum at any roll).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Sequence

import numpy as np

#: Radius of the paper's view spaces, metres.
PAPER_VIEW_RADIUS = 0.4

_UNIT_TOLERANCE = 1e-6


def as_vector(value, name: str, size: int) -> np.ndarray:
    """``value`` as a finite float64 ``(size,)`` vector; ValueError naming ``name`` otherwise."""
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {size} numbers, got {value!r}") from None
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} components, got {array.shape[0]}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} has NaN or Inf components: {array.tolist()}")
    return array


@dataclass(frozen=True, eq=False)
class View:
    """A candidate camera pose: ``id``, ``position`` (3,) metres, ``orientation`` (x, y, z, w).

    The orientation must be a unit quaternion (norm within 1e-6 of 1); it is stored with w >= 0.
    ``band`` is the height band's label of a view built with height bands
    (:func:`tpvp.viewspace.box`, :func:`tpvp.viewspace.shell`), else None.
    """

    id: str
    position: np.ndarray
    orientation: np.ndarray
    band: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"view id must be a non-empty string, got {self.id!r}")
        if self.band is not None and not (isinstance(self.band, str) and self.band):
            raise ValueError(f"view {self.id!r} band must be a non-empty string or None, got {self.band!r}")
        position = as_vector(self.position, f"view {self.id!r} position", 3)
        quat = as_vector(self.orientation, f"view {self.id!r} orientation", 4)
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > _UNIT_TOLERANCE:
            raise ValueError(
                f"view {self.id!r} orientation must be a unit quaternion (x, y, z, w); its norm is {norm:.6g}"
            )
        quat = quat / norm
        if quat[3] < 0:
            quat = -quat
        position.setflags(write=False)
        quat.setflags(write=False)
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "orientation", quat)

    def summary(self) -> dict:
        """Plain, JSON-ready data: ``id``, ``position`` (metres) and ``orientation`` (x, y, z, w)."""
        return {"id": self.id, "position": [float(x) for x in self.position],
                "orientation": [float(x) for x in self.orientation]}

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation camera -> world; columns are the camera's x (right), y (down), z (forward)."""
        return quaternion_to_matrix(self.orientation)

    @property
    def forward(self) -> np.ndarray:
        """The optical axis (camera z) in the world frame, unit length."""
        return self.rotation[:, 2]

    @property
    def matrix(self) -> np.ndarray:
        """4x4 homogeneous pose camera -> world."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.position
        return m

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, View):
            return NotImplemented
        return (self.id == other.id and np.array_equal(self.position, other.position)
                and np.array_equal(self.orientation, other.orientation) and self.band == other.band)

    def __hash__(self) -> int:
        return hash((self.id, self.position.tobytes(), self.orientation.tobytes(), self.band))

    def __repr__(self) -> str:
        p = ", ".join(f"{v:.4f}" for v in self.position)
        return f"View(id={self.id!r}, position=({p}))"


def repeated_ids(ids) -> list[str]:
    """The ids that occur more than once in ``ids``, sorted (empty when all are unique)."""
    seen: set[str] = set()
    return sorted({i for i in ids if i in seen or seen.add(i)})


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=np.float64)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3x3 rotation matrix."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got {m.shape}")
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise ValueError("matrix is not a rotation (orthonormal with determinant +1)")
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def look_at(position, target) -> np.ndarray:
    """Quaternion (x, y, z, w) of a camera at ``position`` whose optical axis points at ``target``.

    Roll as documented in the module: image x horizontal, image y downward.
    """
    position = as_vector(position, "position", 3)
    target = as_vector(target, "target", 3)
    forward = target - position
    distance = np.linalg.norm(forward)
    if distance < 1e-12:
        raise ValueError("camera position coincides with its target; the optical axis is undefined")
    z = forward / distance
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return matrix_to_quaternion(np.column_stack([x, y, z]))


def rotation_z(degrees: float) -> np.ndarray:
    """3x3 rotation by ``degrees`` about the world z axis (counter-clockwise seen from above)."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotate_z(points, degrees: float) -> np.ndarray:
    """``points`` (N, 3) metres turned by ``degrees`` about the world z axis through the origin,
    as a new float64 ``(N, 3)`` array."""
    return np.asarray(points, dtype=np.float64) @ rotation_z(degrees).T


@dataclass(frozen=True)
class ViewSpace:
    """An ordered set of candidate views around ``center`` (3,), nominal ``radius`` in metres."""

    views: tuple[View, ...]
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = PAPER_VIEW_RADIUS
    name: str = "custom"

    def __post_init__(self) -> None:
        views = tuple(self.views)
        if not views:
            raise ValueError("a view space needs at least one view")
        for v in views:
            if not isinstance(v, View):
                raise ValueError(f"view space entries must be View objects, got {type(v).__name__}")
        dup = repeated_ids(v.id for v in views)
        if dup:
            raise ValueError(f"duplicate view ids in view space: {', '.join(dup)}")
        center = as_vector(self.center, "view space center", 3)
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"view space radius must be positive, got {self.radius}")
        center.setflags(write=False)
        object.__setattr__(self, "views", views)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "_index", {v.id: i for i, v in enumerate(views)})

    def __len__(self) -> int:
        return len(self.views)

    def __iter__(self) -> Iterator[View]:
        return iter(self.views)

    def __getitem__(self, i: int) -> View:
        return self.views[i]

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.views)

    @property
    def positions(self) -> np.ndarray:
        """``(V, 3)`` view positions, metres."""
        return np.array([v.position for v in self.views])

    def index(self, view_id: str) -> int:
        """Position of ``view_id`` in the space; :class:`ValueError` when it is not in it."""
        try:
            return self._index[view_id]  # type: ignore[attr-defined]
        except KeyError:
            raise ValueError(f"view id {view_id!r} is not in view space {self.name!r}") from None

    def get(self, view_id: str) -> View:
        return self.views[self.index(view_id)]

    def indices(self, view_ids: Iterable[str]) -> list[int]:
        return [self.index(i) for i in view_ids]

    def subset(self, view_ids: Sequence[str]) -> "ViewSpace":
        return ViewSpace(tuple(self.get(i) for i in view_ids), self.center, self.radius, self.name)
