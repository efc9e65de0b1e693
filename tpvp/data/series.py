"""Plant series (time-ordered clouds of one plant in one frame) and the paper's normalisation.

A *plant series* is a directory of point-cloud files of one plant, all in one world frame, ordered
by file name (dates such as ``03-05`` or Unix times sort correctly). Consecutive frames form
(prior, current) pairs, the unit of the paper's experiments.

The paper works at one scale: each pair is mapped by one similarity (the same for prior and
current) so the current plant's centroid is at the origin and its largest distance from that
centroid is 0.12 m (docs/method.md#the-pipeline, "All lengths assume a plant normalised to about 0.12 m").
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tpvp.data.readers import _SUFFIX_FORMAT, read_cloud, validate_points

#: Largest distance of the normalised current plant from its centroid, metres (paper Sec. III).
PAPER_RADIUS = 0.12
#: Metres per file unit, by name (``--units`` of the benchmarks).
UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}

_SAMPLES = Path(__file__).with_name("samples")


@dataclass(frozen=True)
class Frame:
    """One scan of a series: its name (file stem) and path."""

    name: str
    path: Path

    def load(self) -> np.ndarray:
        """The frame's points, ``(N, 3)`` ``float64`` in the file's units."""
        return read_cloud(self.path)


@dataclass(frozen=True)
class PlantSeries:
    """Time-ordered frames of one plant in one frame of reference."""

    name: str
    frames: tuple[Frame, ...]

    def __len__(self) -> int:
        return len(self.frames)

    def pairs(self, last: int | None = None) -> list[tuple[Frame, Frame]]:
        """Consecutive (prior, current) frame pairs; ``last`` keeps only the last ones."""
        pairs = list(zip(self.frames[:-1], self.frames[1:]))
        return pairs if last is None else pairs[-last:]


def load_series(directory: str | os.PathLike, *, name: str | None = None) -> PlantSeries:
    """The plant series in ``directory``: every point-cloud file in it, ordered by file name.

    Files of other kinds (licences, skeleton graphs, calibration) are ignored. Raises
    :class:`ValueError` when the directory does not exist or holds fewer than one cloud.
    """
    root = Path(directory)
    if not root.is_dir():
        raise ValueError(f"plant series directory {os.fspath(root)!r} does not exist")
    files = sorted(
        p for p in root.iterdir()
        if p.is_file() and p.suffix.lower() in _SUFFIX_FORMAT and not _is_side_file(p)
    )
    if not files:
        raise ValueError(f"{os.fspath(root)!r} holds no point-cloud files ({', '.join(sorted(_SUFFIX_FORMAT))})")
    frames = tuple(Frame(_stem(p), p) for p in files)
    return PlantSeries(name or root.name, frames)


def _is_side_file(path: Path) -> bool:
    # 4d_plant_registration ships skeletons (*.graph.txt), correspondences (*.corres.txt) and
    # per-node transforms (*.reg.npy) beside the scans: they are not clouds.
    if path.stem.upper() in ("LICENSE", "LICENCE", "README", "NOTICE", "CITATION", "COPYING"):
        return True
    return any(path.name.endswith(s) for s in (".graph.txt", ".corres.txt", ".reg.npy"))


def _stem(path: Path) -> str:
    return path.name[: -len(path.suffix)] if path.suffix else path.name


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * (x - origin)``: maps a pair's file units into the normalised frame."""

    scale: float
    origin: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` file-unit points into the normalised frame (metres)."""
        return (np.asarray(points, dtype=np.float64) - self.origin) * self.scale

    def invert(self, points: np.ndarray) -> np.ndarray:
        """Map normalised ``(N, 3)`` points back into file units."""
        return np.asarray(points, dtype=np.float64) / self.scale + self.origin


def normalising_similarity(current: np.ndarray, *, radius: float = PAPER_RADIUS) -> Similarity:
    """The similarity that puts ``current``'s centroid at 0 and its farthest point at ``radius``."""
    pts = validate_points(current, "current")
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}")
    centroid = pts.mean(axis=0)
    extent = float(np.linalg.norm(pts - centroid, axis=1).max())
    if extent == 0.0:
        raise ValueError("current cloud has zero extent (all points coincide); cannot normalise")
    return Similarity(radius / extent, centroid)


def normalise_pair(
    prior: np.ndarray, current: np.ndarray, *, radius: float = PAPER_RADIUS
) -> tuple[np.ndarray, np.ndarray, Similarity]:
    """Map a (prior, current) pair by one common similarity, as the paper's experiments do.

    Returns ``(prior_n, current_n, similarity)``: the current plant's centroid is at the origin
    and its largest distance from it is ``radius`` metres; the prior moves with it, so growth and
    deformation between the two are kept.
    """
    prior = validate_points(prior, "prior")
    sim = normalising_similarity(current, radius=radius)
    return sim.apply(prior), sim.apply(current), sim


@dataclass(frozen=True)
class PlantPair:
    """A normalised (prior, current) pair of one plant: ``label`` like ``tomato/03-08->03-10``.

    ``metres_per_unit``: the files' unit in metres (None when not known), so that
    :meth:`true_size` can put normalised points back at the plant's true size.
    """

    label: str
    prior: np.ndarray
    current: np.ndarray
    similarity: Similarity
    metres_per_unit: float | None = None

    def true_size(self, points: np.ndarray) -> np.ndarray:
        """Normalised ``(N, 3)`` points at the plant's true size and place: metres, file frame."""
        if self.metres_per_unit is None:
            raise ValueError(f"pair {self.label!r}: the files' unit is not known (give the units)")
        return self.similarity.invert(points) * self.metres_per_unit

    @property
    def metres_per_normalised_metre(self) -> float:
        """The true plant's size over the normalised one (its plant scale at 0.12 m)."""
        if self.metres_per_unit is None:
            raise ValueError(f"pair {self.label!r}: the files' unit is not known (give the units)")
        return self.metres_per_unit / self.similarity.scale


def bundled_dir() -> Path:
    """The directory of the real plant sample shipped inside the package."""
    return _SAMPLES


def bundled_series() -> list[PlantSeries]:
    """The plant series bundled with the package (down-sampled real scans; see NOTICE.md)."""
    return [load_series(p) for p in sorted(_SAMPLES.iterdir()) if p.is_dir()]


def shared_plants_dir() -> Path | None:
    """``$TPVP_PLANTS_DIR`` or the project's ``../shared/data/plants`` when it exists."""
    env = os.environ.get("TPVP_PLANTS_DIR")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [parent / "shared" / "data" / "plants" for parent in here.parents]
    candidates += [Path.cwd().parent / "shared" / "data" / "plants"]
    return next((c for c in candidates if c.is_dir()), None)


#: The paper's protocol on the shared data: (series directory, kind, number of last pairs, units
#: of the files: both in millimetres, see the data notes).
PAPER_SERIES = (("prbonn_4d_tomato", "tomato", 3, "mm"), ("phenotrack3d_maize_2022", "maize", 3, "mm"))


def series_pairs(series: PlantSeries, *, last: int | None = None, kind: str | None = None,
                 radius: float = PAPER_RADIUS, units: str | None = None) -> list[PlantPair]:
    """Every consecutive pair of ``series`` (or the ``last`` ones), normalised; ``units`` (a key
    of :data:`UNITS`) records the files' unit for :meth:`PlantPair.true_size`."""
    if units is not None and units not in UNITS:
        raise ValueError(f"units must be one of {sorted(UNITS)}, got {units!r}")
    out = []
    for prior_f, current_f in series.pairs(last):
        prior, current, sim = normalise_pair(prior_f.load(), current_f.load(), radius=radius)
        out.append(PlantPair(f"{kind or series.name}/{prior_f.name}->{current_f.name}", prior, current, sim,
                             None if units is None else UNITS[units]))
    return out


def paper_pairs(root: str | os.PathLike | None = None, *, quick: bool = False) -> list[PlantPair]:
    """The benchmark pairs, normalised: 3 tomato + 3 late-stage maize pairs of the shared data.

    ``quick`` returns the bundled sample's pairs instead (no shared data needed). ``root`` is a
    ``plants`` directory holding ``prbonn_4d_tomato`` and ``phenotrack3d_maize_2022``.
    """
    if quick:  # the bundled samples keep the shared files' millimetres
        return [pair for s in bundled_series() for pair in series_pairs(s, last=2, kind=s.name, units="mm")]
    base = Path(root) if root is not None else shared_plants_dir()
    if base is None or not base.is_dir():
        raise ValueError("the shared plant data was not found: pass its directory or set TPVP_PLANTS_DIR")
    pairs: list[PlantPair] = []
    for folder, kind, last, units in PAPER_SERIES:
        pairs += series_pairs(load_series(base / folder), last=last, kind=kind, units=units)
    return pairs


def dataset_pairs(directories, *, last: int | None = None, units: str | None = None) -> list[PlantPair]:
    """Normalised consecutive pairs of any plant-series directories given by a user (files in
    ``units``, when given)."""
    pairs: list[PlantPair] = []
    for directory in directories:
        pairs += series_pairs(load_series(directory), last=last, units=units)
    return pairs
