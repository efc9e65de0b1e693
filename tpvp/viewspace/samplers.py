"""View-space builders: the paper's sphere and hemisphere, and Poisson-disk samples of a box or
a spherical shell (a robot arm's reachable space).

The paper's view spaces: the 63-view sphere is N. J. A. Sloane's 63-point packing at radius
0.4 m, reordered so its first 32 views are the upper half; the 32-view hemisphere is exactly the
sphere file's first 32 lines. View ids are the 0-based line index as strings ("0" ... "62").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from tpvp.viewspace.types import PAPER_VIEW_RADIUS, View, ViewSpace, as_vector, look_at, rotation_z

_FILES = Path(__file__).parent.parent / "data" / "viewspaces"

#: The released code's initial views (docs/method.md#the-simulator-behind-the-published-numbers): ids in the paper's view-space files.
PAPER_INITIAL_VIEWS = {"near_horizontal": "17", "oblique": "8", "near_top": "21"}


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
    center = as_vector(center, "center", 3)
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
    center = as_vector(center, "center", 3)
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
    center = as_vector(center, "center", 3)
    size = as_vector(size, "size", 3)
    if not (size > 0).all():
        raise ValueError(f"size must be positive along every axis, got {size.tolist()}")
    if side not in ("both", "left", "right"):
        raise ValueError(f"side must be 'both', 'left' or 'right', got {side!r}")
    if not np.isfinite(yaw_deg):
        raise ValueError(f"yaw_deg must be finite, got {yaw_deg!r}")
    rotation = rotation_z(yaw_deg)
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
    center = as_vector(center, "center", 3)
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
    target = center if target is None else as_vector(target, "target", 3)
    z0, z1 = (target[2], target[2]) if axis_z is None else as_vector(axis_z, "axis_z", 2)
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
