"""View spaces: candidate camera poses around the plant.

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

The paper's view spaces: the 63-view sphere is N. J. A. Sloane's 63-point packing at radius
0.4 m, reordered so its first 32 views are the upper half; the 32-view hemisphere is exactly the
sphere file's first 32 lines. View ids are the 0-based line index as strings ("0" ... "62").
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Literal, Mapping, Sequence

import numpy as np

_FILES = Path(__file__).with_name("data") / "viewspaces"

#: The released code's initial views (docs/method.md#the-simulator-behind-the-published-numbers): ids in the paper's view-space files.
PAPER_INITIAL_VIEWS = {"near_horizontal": "17", "oblique": "8", "near_top": "21"}

#: Radius of the paper's view spaces, metres.
PAPER_VIEW_RADIUS = 0.4

_UNIT_TOLERANCE = 1e-6
#: A quaternion that arrives from outside (a request's view, a frame's pose) whose norm is within
#: this of 1 (relative: float noise, rounding in a file) is normalised; any other is refused.
QUATERNION_TOLERANCE = 1e-3


def _as_vector(value, name: str, size: int) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {size} numbers, got {value!r}") from None
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} components, got {array.shape[0]}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} has NaN or Inf components: {array.tolist()}")
    return array


def unit_quaternion(value, name: str) -> np.ndarray:
    """``value`` as a unit quaternion (x, y, z, w), float64 ``(4,)``.

    A norm within :data:`QUATERNION_TOLERANCE` of 1 is float noise and is divided out; any other
    norm (a zero quaternion, an unnormalised one such as (0, 0, 0, 2)) is a mistake in the input:
    :class:`~tpvp.errors.InputError` ``invalid_orientation`` naming ``name`` and the norm (in
    ``details``). A malformed value (not 4 finite numbers) raises ValueError naming ``name``.
    """
    from tpvp.errors import InputError

    quat = _as_vector(value, name, 4)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        what = "it is the zero quaternion" if norm == 0.0 else f"its norm is {norm:.6g}"
        raise InputError(f"{name} must be a unit quaternion (x, y, z, w); {what} (accepted: within "
                         f"{QUATERNION_TOLERANCE:g} of 1, then normalised)", "invalid_orientation", {"norm": norm})
    return quat / norm


@dataclass(frozen=True, eq=False)
class View:
    """A candidate camera pose: ``id``, ``position`` (3,) metres, ``orientation`` (x, y, z, w).

    The orientation must be a unit quaternion (norm within 1e-6 of 1); it is stored with w >= 0.
    ``band`` is the height band's label of a view built with height bands (:func:`box`,
    :func:`shell`), else None.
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
        position = _as_vector(self.position, f"view {self.id!r} position", 3)
        quat = _as_vector(self.orientation, f"view {self.id!r} orientation", 4)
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


def check_view_ids(ids: Sequence[str], start: str | None = None) -> None:
    """:class:`~tpvp.errors.InputError` ``invalid_views`` unless the ids are unique and ``start``
    (if given) is one of them."""
    from tpvp.errors import InputError

    repeated = repeated_ids(ids)
    if repeated:
        raise InputError(f"view ids must be unique; repeated: {', '.join(repeated[:5])}", "invalid_views")
    if start is not None and start not in ids:
        raise InputError(f"start {start!r} is not the id of one of the views", "invalid_views")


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
    position = _as_vector(position, "position", 3)
    target = _as_vector(target, "target", 3)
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
        center = _as_vector(self.center, "view space center", 3)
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


def from_positions(
    positions, *, center=(0.0, 0.0, 0.0), ids: Sequence[str] | None = None, name: str = "custom",
    radius: float | None = None,
) -> ViewSpace:
    """A view space of cameras at ``positions`` (V, 3) metres, each looking at ``center``."""
    pts = np.asarray(positions, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"positions must have shape (V, 3) with V >= 1, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("positions hold NaN or Inf")
    center = _as_vector(center, "center", 3)
    ids = [str(i) for i in range(len(pts))] if ids is None else [str(i) for i in ids]
    if len(ids) != len(pts):
        raise ValueError(f"{len(ids)} ids given for {len(pts)} positions")
    views = tuple(View(i, p, look_at(p, center)) for i, p in zip(ids, pts))
    if radius is None:
        radius = float(np.linalg.norm(pts - center, axis=1).mean())
    return ViewSpace(views, center, radius, name)


def _read_count_file(path: Path) -> np.ndarray:
    lines = path.read_text().split("\n")
    count = int(lines[0])
    pts = np.array([[float(v) for v in line.split()] for line in lines[1: count + 1]])
    return pts


def sloane_packing(n: int) -> np.ndarray | None:
    """Sloane's ``n``-point spherical code (unit vectors, file order) when bundled, else None."""
    path = _FILES / f"pack.3.{n}.txt"
    if not path.is_file():
        return None
    return np.loadtxt(path).reshape(-1, 3)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (golden-angle spiral), upper pole first."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _unit_directions(n: int, *, upper_only: bool) -> np.ndarray:
    if n < 1:
        raise ValueError(f"a view space needs n >= 1 views, got {n}")
    if upper_only:
        # Upper half of a 2n-point code (z >= 0), at least n of them; take n with largest z.
        dirs = sloane_packing(2 * n)
        dirs = fibonacci_sphere(2 * n) if dirs is None else dirs
        upper = dirs[dirs[:, 2] >= -1e-9]
        if len(upper) < n:
            upper = dirs[np.argsort(-dirs[:, 2])[:n]]
        return upper[:n]
    dirs = sloane_packing(n)
    return fibonacci_sphere(n) if dirs is None else dirs


def _space(name: str, n: int, paper_n: int, paper_file: str, radius: float, center) -> ViewSpace:
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be positive, got {radius}")
    if n == paper_n:
        dirs = _read_count_file(_FILES / paper_file)
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    else:
        dirs = _unit_directions(n, upper_only=name == "hemisphere")
    center = _as_vector(center, "center", 3)
    return from_positions(center + radius * dirs, center=center, name=name, radius=radius)


def sphere(n: int = 63, *, radius: float = PAPER_VIEW_RADIUS, center=(0.0, 0.0, 0.0)) -> ViewSpace:
    """A sphere of ``n`` views at ``radius`` around ``center``, looking at it.

    ``n = 63`` is the paper's view space (its file's order); other ``n`` use Sloane's packing
    when one is bundled and a Fibonacci spiral otherwise.
    """
    return _space("sphere", n, 63, "view_space_sphere63.txt", radius, center)


def hemisphere(n: int = 32, *, radius: float = PAPER_VIEW_RADIUS, center=(0.0, 0.0, 0.0)) -> ViewSpace:
    """A hemisphere (z >= centre z) of ``n`` views; ``n = 32`` is the paper's view space."""
    return _space("hemisphere", n, 32, "view_space_hemisphere32.txt", radius, center)


def by_name(name: str, *, n: int | None = None, radius: float = PAPER_VIEW_RADIUS, center=(0.0, 0.0, 0.0)) -> ViewSpace:
    """``"hemisphere"`` or ``"sphere"`` (paper sizes unless ``n`` is given)."""
    if name == "hemisphere":
        return hemisphere(32 if n is None else n, radius=radius, center=center)
    if name == "sphere":
        return sphere(63 if n is None else n, radius=radius, center=center)
    raise ValueError(f"unknown view space {name!r}; use 'hemisphere' or 'sphere'")


# --------------------------------------------------------------------------------------------
# Large reachable view spaces: Poisson-disk samples of a box or a spherical shell

#: Candidate pool per requested view of :func:`poisson_disk`'s callers (the sampler picks among
#: them; more candidates give a denser, more even sample at more cost).
_POOL_PER_VIEW = 12

#: Random sequential packing density of equal spheres in 3-D (about 0.38): n samples whose
#: spacing is r fill about this fraction of the volume with balls of radius r / 2. Gives the
#: sampler's first guess of the spacing.
_PACKING_DENSITY = 0.38

Aim = Literal["centroid", "axis"]


@dataclass(frozen=True)
class HeightBand:
    """A slab ``z_min <= z < z_max`` (world z, metres) of a view space, sampled on its own."""

    label: str
    z_min: float
    z_max: float

    def __post_init__(self) -> None:
        if not isinstance(self.label, str) or not self.label:
            raise ValueError(f"height band label must be a non-empty string, got {self.label!r}")
        if not (np.isfinite(self.z_min) and np.isfinite(self.z_max) and self.z_max > self.z_min):
            raise ValueError(f"height band {self.label!r} needs finite z_min < z_max, got {self.z_min}, {self.z_max}")


def poisson_disk(candidates: np.ndarray, n: int, *, volume: float) -> tuple[np.ndarray, float]:
    """Pick ``n`` of ``candidates`` (M, 3) no two closer than a spacing as large as possible.

    Dart throwing over a finite pool (the candidates, in their given, random order): a dart is
    kept when it lies at least ``r`` from every dart kept before it, and throwing stops at ``n``
    kept darts. The spacing ``r`` is bisected (relative precision 1e-3) between a spacing at
    which the pool yields ``n`` darts and one at which it does not, the upper end starting at
    1.3 times the spacing of a random sequential packing of ``n`` points in ``volume`` (m^3)
    (doubled while the pool still yields ``n`` there). The result is a Poisson-disk sample: uniform
    in the region, with a guaranteed minimum distance ``r`` between any two samples.

    Returns:
        ``(indices (n,) int64 into candidates in throwing order, r in metres)``.

    Raises:
        ValueError: When the pool holds fewer than ``n`` candidates, or its positions cannot be
            told apart at the precision of their coordinates (a region far from the origin).
    """
    from scipy.spatial import cKDTree

    pool = np.asarray(candidates, dtype=np.float64)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if len(pool) < n:
        raise ValueError(f"only {len(pool)} candidate positions for n = {n} views; enlarge the region or lower n")
    if n == 1:
        return np.zeros(1, dtype=np.int64), 0.0
    r_hi = 1.3 * (6.0 * _PACKING_DENSITY * max(volume, 1e-12) / (np.pi * n)) ** (1.0 / 3.0)
    tree = cKDTree(pool)
    pairs = tree.query_pairs(r_hi, output_type="ndarray")
    graph = _neighbour_graph(pool, pairs)
    for _ in range(_MAX_HALVINGS):  # the guess was too small: widen it (bounded: the pool is finite)
        if len(_throw(graph, r_hi, n)) < n:
            break
        r_hi *= 2.0
        graph = _neighbour_graph(pool, tree.query_pairs(r_hi, output_type="ndarray"))
    else:
        raise ValueError(f"no spacing was found at which the region holds fewer than n = {n} views")
    r_lo = 0.0
    # bisection to relative precision 1e-3 (about 10 steps); the bound stops it where the floats
    # of a far-away region cannot resolve r any further
    for _ in range(_MAX_HALVINGS):
        if r_hi - r_lo <= 1e-3 * r_hi:
            break
        r = 0.5 * (r_lo + r_hi)
        r_lo, r_hi = (r, r_hi) if len(_throw(graph, r, n)) >= n else (r_lo, r)
    if not r_lo > 0:
        raise ValueError(f"the region's candidate positions coincide at the precision of their coordinates "
                         f"(largest |coordinate| {float(np.abs(pool).max()):.3g} m): no {n} distinct views fit; "
                         "give the region in a frame near the origin")
    return np.asarray(_throw(graph, r_lo, n), dtype=np.int64), float(r_lo)


#: Most doublings / halvings of the spacing in :func:`poisson_disk` (2^64 spans any float range of use).
_MAX_HALVINGS = 64


def _neighbour_graph(pool: np.ndarray, pairs: np.ndarray):
    """CSR adjacency (indptr, neighbour, distance) of the candidate pairs, both directions."""
    a = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    b = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
    order = np.argsort(a, kind="stable")
    a, b = a[order], b[order]
    distance = np.linalg.norm(pool[a] - pool[b], axis=1)
    indptr = np.searchsorted(a, np.arange(len(pool) + 1))
    return indptr, b, distance


def _throw(graph, r: float, n: int) -> list[int]:
    """Greedy darts over the pool in order at spacing ``r``; at most ``n`` kept."""
    indptr, neighbour, distance = graph
    blocked = np.zeros(len(indptr) - 1, dtype=bool)
    kept: list[int] = []
    for i in range(len(blocked)):
        if blocked[i]:
            continue
        kept.append(i)
        if len(kept) == n:
            break
        lo, hi = indptr[i], indptr[i + 1]
        blocked[neighbour[lo:hi][distance[lo:hi] < r]] = True
    return kept


def box(
    center,
    size,
    *,
    yaw_deg: float = 0.0,
    side: Literal["both", "left", "right"] = "both",
    **options,
) -> ViewSpace:
    """A Poisson-disk sample of ``n`` camera positions in an oriented box, each looking at the plant.

    The box (a crop-row segment's reachable space) has centre ``center`` (3,) and edges
    ``size`` (3,) metres along its own x (the row), y (across it) and z (up) axes, turned by
    ``yaw_deg`` about world z. ``side`` keeps both halves across the row or only the half at
    local y > 0 (``"left"``) or y < 0 (``"right"``): an arm on one side of the row.
    ``options``: ``n`` (default 1000), ``target``, ``aim``, ``axis_z``, ``clearance``,
    ``bands``, ``points`` and ``seed``, as documented in :func:`shell`.
    """
    center = _as_vector(center, "center", 3)
    size = _as_vector(size, "size", 3)
    if not (size > 0).all():
        raise ValueError(f"size must be positive along every axis, got {size.tolist()}")
    if side not in ("both", "left", "right"):
        raise ValueError(f"side must be 'both', 'left' or 'right', got {side!r}")
    if not np.isfinite(yaw_deg):
        raise ValueError(f"yaw_deg must be finite, got {yaw_deg!r}")
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    y_lo, y_hi = {"both": (-0.5, 0.5), "left": (0.0, 0.5), "right": (-0.5, 0.0)}[side]
    lo = np.array([-0.5, y_lo, -0.5]) * size
    hi = np.array([0.5, y_hi, 0.5]) * size

    def draw(rng: np.random.Generator, m: int) -> np.ndarray:
        return center + rng.uniform(lo, hi, size=(m, 3)) @ rotation.T

    return _sampled_space("box", draw, float(np.prod(hi - lo)), center=center, **options)


def shell(
    center,
    inner_radius: float,
    outer_radius: float,
    *,
    min_elevation_deg: float = -90.0,
    max_elevation_deg: float = 90.0,
    **options,
) -> ViewSpace:
    """A Poisson-disk sample of ``n`` camera positions in a spherical shell around ``center``.

    Positions lie between ``inner_radius`` and ``outer_radius`` (metres) from ``center`` (3,),
    at elevations (angle above the horizontal plane through the centre) in
    ``[min_elevation_deg, max_elevation_deg]``. ``options``, common to both builders:

    Args:
        n: Number of views (default 1000).
        target: The plant's centroid (3,) metres; default ``center``.
        aim: ``"centroid"``: every view looks at ``target``; ``"axis"``: at the nearest
            point of the plant's vertical axis (the segment through ``target`` from
            ``axis_z[0]`` to ``axis_z[1]``), so low views look at the stem's base and high
            views at its top.
        axis_z: The axis' z range (world metres); default the target's height alone.
        clearance: Minimum distance of a view from the plant, metres: from ``points`` when
            given, else from the axis segment (from ``target`` in ``"centroid"`` mode without
            ``axis_z``).
        bands: Height bands; each is sampled on its own with a share of ``n`` proportional to
            its part of the region's volume, and its label is kept on its views
            (:attr:`View.band`) and prefixes their ids (``"<label>:<k>"``). Without bands the ids
            are ``"0"`` ... ``"n-1"``.
        points: Optional (N, 3) plant cloud, metres, for ``clearance``.
        seed: Seed of the sample: the same arguments give the same views and ids.
    """
    center = _as_vector(center, "center", 3)
    if not (np.isfinite(inner_radius) and np.isfinite(outer_radius) and 0 <= inner_radius < outer_radius):
        raise ValueError(f"need 0 <= inner_radius < outer_radius, got {inner_radius}, {outer_radius}")
    if not -90.0 <= min_elevation_deg < max_elevation_deg <= 90.0:
        raise ValueError(
            f"need -90 <= min_elevation_deg < max_elevation_deg <= 90, got {min_elevation_deg}, {max_elevation_deg}"
        )
    z_lo, z_hi = np.sin(np.radians([min_elevation_deg, max_elevation_deg]))

    def draw(rng: np.random.Generator, m: int) -> np.ndarray:
        # Uniform in volume: r^3 uniform between the radii, sin(elevation) uniform in its range.
        r = np.cbrt(rng.uniform(inner_radius ** 3, outer_radius ** 3, m))
        z = rng.uniform(z_lo, z_hi, m)
        phi = rng.uniform(0.0, 2.0 * np.pi, m)
        rho = np.sqrt(1.0 - z * z)
        return center + r[:, None] * np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])

    volume = 2.0 * np.pi / 3.0 * (outer_radius ** 3 - inner_radius ** 3) * (z_hi - z_lo)
    return _sampled_space("shell", draw, volume, center=center, **options)


def _sampled_space(
    name: str,
    draw,
    volume: float,
    *,
    center: np.ndarray,
    n: int = 1000,
    target=None,
    aim: Aim = "centroid",
    axis_z: tuple[float, float] | None = None,
    clearance: float = 0.0,
    bands: Sequence[HeightBand] = (),
    points: np.ndarray | None = None,
    seed: int = 0,
) -> ViewSpace:
    """The views of ``n`` Poisson-disk positions from ``draw(rng, m)`` (region of ``volume`` m^3)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if aim not in ("centroid", "axis"):
        raise ValueError(f"aim must be 'centroid' or 'axis', got {aim!r}")
    if not (np.isfinite(clearance) and clearance >= 0):
        raise ValueError(f"clearance must be >= 0, got {clearance!r}")
    target = center if target is None else _as_vector(target, "target", 3)
    z0, z1 = (target[2], target[2]) if axis_z is None else _as_vector(axis_z, "axis_z", 2)
    if z1 < z0:
        raise ValueError(f"axis_z must be (bottom, top) with bottom <= top, got {[z0, z1]}")
    bands = tuple(bands)
    if len({b.label for b in bands}) != len(bands):
        raise ValueError("height band labels must be unique")

    rng = np.random.default_rng(seed)
    m = _POOL_PER_VIEW * int(n)
    pool = draw(rng, m)
    on_axis = np.column_stack([np.broadcast_to(target[:2], (m, 2)), np.clip(pool[:, 2], z0, z1)])
    away = np.linalg.norm(pool - on_axis, axis=1) > max(clearance, 1e-9)
    if points is not None and clearance > 0:
        from tpvp.neighbours import Neighbours

        dist, _ = Neighbours(np.asarray(points, dtype=np.float64)).query(pool)
        away &= dist >= clearance
    groups = [(None, away)] if not bands else [
        (b.label, away & (pool[:, 2] >= b.z_min) & (pool[:, 2] < b.z_max)) for b in bands
    ]
    counts = _shares(n, [int(g.sum()) for _, g in groups])
    views: list[View] = []
    for (label, member), k in zip(groups, counts):
        if k == 0:
            continue
        idx = np.flatnonzero(member)
        picked, _ = poisson_disk(pool[idx], k, volume=volume * len(idx) / m)
        for j, p in enumerate(pool[idx[picked]]):
            point = target if aim == "centroid" else np.array([target[0], target[1], np.clip(p[2], z0, z1)])
            views.append(View(str(j) if label is None else f"{label}:{j}", p, look_at(p, point), label))
    radius = float(np.linalg.norm(np.array([v.position for v in views]) - target, axis=1).mean())
    return ViewSpace(tuple(views), target, radius, name)


def _shares(n: int, sizes: list[int]) -> list[int]:
    """Split ``n`` over groups proportionally to ``sizes`` (largest remainder, ties to the first)."""
    total = sum(sizes)
    if total == 0:
        raise ValueError("no candidate position is left in the region (clearance, side or bands exclude all)")
    exact = np.array(sizes, dtype=np.float64) * n / total
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    return counts.tolist()


#: The sampled view-space builders by name (the service's ``view_space.builder.kind``).
BUILDERS = {"box": box, "shell": shell}


def build(kind: str, /, **params) -> ViewSpace:
    """The view space of builder ``kind`` (``"box"`` or ``"shell"``) with keyword ``params``.

    ``bands`` may hold :class:`HeightBand` objects or mappings with ``label``, ``z_min`` and
    ``z_max``; every other parameter is that of :func:`box` or :func:`shell`.
    """
    if kind not in BUILDERS:
        raise ValueError(f"kind must be one of {sorted(BUILDERS)}, got {kind!r}")
    bands = [b if isinstance(b, HeightBand) else HeightBand(**b) for b in params.pop("bands", None) or ()]
    return BUILDERS[kind](**params, bands=bands)


# --------------------------------------------------------------------------------------------
# A planning request's view ids


def view_indices(view_space: ViewSpace, ids: Sequence[str], name: str) -> list[int]:
    """Indices of ``ids`` in ``view_space``; ValueError naming ``name`` for an id not in it."""
    if isinstance(ids, str):
        raise ValueError(f"{name} must be a sequence of view ids, not a single string")
    out = []
    for view_id in ids:
        try:
            out.append(view_space.index(str(view_id)))
        except ValueError:
            raise ValueError(f"{name}: view id {view_id!r} is not in view space "
                             f"{view_space.name!r}") from None
    return out


def view_cost_array(view_space: ViewSpace, view_costs: Mapping[str, float] | None) -> np.ndarray | None:
    """Per-view costs (id -> finite cost > 0; missing ids cost 1) as a ``(V,)`` array, or None."""
    if view_costs is None:
        return None
    costs = np.ones(len(view_space))
    for view_id, value in view_costs.items():
        idx = view_indices(view_space, [view_id], "view_costs")[0]
        value = float(value)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"view_costs[{view_id!r}] must be finite and > 0, got {value!r}")
        costs[idx] = value
    return costs


@dataclass(frozen=True)
class PlanRequest:
    """A planning cycle's view ids as indices into its view space: the visited and forbidden
    views, the path's start (``current_view``, default the last visited; None: a free start)
    and the per-view costs (None: all 1)."""

    visited: list[int]
    forbidden: list[int]
    start: int | None
    costs: np.ndarray | None


def check_plan_request(view_space: ViewSpace, *, visited: Sequence[str] = (), current_view: str | None = None,
                       forbidden: Sequence[str] = (), view_costs: Mapping[str, float] | None = None) -> PlanRequest:
    """The ids and costs of a planning cycle checked against ``view_space`` (ValueError naming
    what is wrong), so a caller can refuse a bad request before any registration's work."""
    visited_idx = view_indices(view_space, visited, "visited")
    forbidden_idx = view_indices(view_space, forbidden, "forbidden")
    costs = view_cost_array(view_space, view_costs)
    if current_view is None and visited:
        current_view = visited[-1]
    start = None if current_view is None else view_indices(view_space, [current_view], "current_view")[0]
    return PlanRequest(visited_idx, forbidden_idx, start, costs)


# --------------------------------------------------------------------------------------------
# A view space as a request describes it


@functools.lru_cache(maxsize=64)
def _preset(name: str, n: int | None, radius: float, center: tuple[float, ...]) -> ViewSpace:
    """A preset view space, built once per process (15 ms each for the paper's hemisphere)."""
    return by_name(name, n=n, radius=radius, center=center)


def requested_view_space(
    *,
    preset: str | None = None,
    n: int | None = None,
    radius: float | None = None,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    poses: Sequence[tuple[str, Sequence[float], Sequence[float]]] | None = None,
    builder: str | None = None,
    builder_params: dict | None = None,
    max_views: int | None = None,
) -> ViewSpace:
    """The view space of a request: exactly one of a ``preset`` (:func:`by_name` with ``n``,
    ``radius`` (default :data:`PAPER_VIEW_RADIUS`) and ``center``), explicit ``poses`` (``(id,
    position (3,) metres, orientation (4,) x y z w)``, each a unit quaternion within
    :data:`QUATERNION_TOLERANCE` (:func:`unit_quaternion`, then normalised); ``radius``
    default their mean distance from ``center``) or a ``builder`` (:func:`build` with
    ``builder_params``).

    Raises:
        InputError: ``too_many_views`` beyond ``max_views`` (default :data:`tpvp.limits.MAX_VIEWS`),
            ``invalid_views`` on repeated ids, ``invalid_orientation`` on a pose that is not a unit
            quaternion.
        ValueError: On a bad preset, pose or builder parameter.
    """
    from tpvp.limits import MAX_VIEWS, check_view_count

    max_views = MAX_VIEWS if max_views is None else max_views
    if sum(x is not None for x in (preset, poses, builder)) != 1:
        raise ValueError("give exactly one of preset, poses or builder")
    params = dict(builder_params or {})
    wanted = params.get("n") if builder is not None else n if preset is not None else len(poses)
    if wanted is not None:  # before the work of building it
        check_view_count(int(wanted), max_views)
    if builder is not None:
        space = build(builder, **params)
    elif preset is not None:
        space = _preset(preset, n, float(PAPER_VIEW_RADIUS if radius is None else radius),
                        tuple(float(c) for c in center))
    else:
        space = _from_poses(poses, np.asarray(center, dtype=np.float64), radius)
    check_view_count(len(space), max_views)
    return space


def views_of_poses(poses: Sequence[tuple[str, Sequence[float], Sequence[float]]]) -> tuple[View, ...]:
    """The :class:`View` of every request pose ``(id, position (3,) metres, orientation (4,) x y z
    w)``: ids unique (``invalid_views``), each orientation a unit quaternion within
    :data:`QUATERNION_TOLERANCE` (:func:`unit_quaternion`; the error names the pose's index and id)."""
    check_view_ids([str(p[0]) for p in poses])
    views = []
    for index, (view_id, position, orientation) in enumerate(poses):
        name = f"views[{index}] (id {str(view_id)!r})"
        views.append(View(str(view_id), _as_vector(position, f"{name} position", 3),
                          unit_quaternion(orientation, f"{name} orientation")))
    return tuple(views)


def _from_poses(poses, center: np.ndarray, radius: float | None) -> ViewSpace:
    views = views_of_poses(poses)
    if radius is None:
        positions = np.array([v.position for v in views])
        radius = float(np.linalg.norm(positions - center, axis=1).mean()) or PAPER_VIEW_RADIUS
    return ViewSpace(views, center, radius, "custom")
