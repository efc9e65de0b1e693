"""The plant scale: every length of the pipeline is the paper's value times one factor.

The paper tunes its lengths for a plant normalised so that its largest distance from its
centroid is 0.12 m (4 mm graph nodes, 3 / 5 mm inflation, 4 mm surface voxels, ...). A plant of
another size is planned with the same lengths multiplied by its *plant scale*

    s = (largest distance of the plant's points from their centroid) / 0.12 m,

so a 3 cm seedling (radius 0.03 m) has s = 0.25 and a 2 m maize (radius about 1.2 m) s = 10.
Planning is then invariant under a uniform scaling of all its inputs (clouds, view space,
camera range). ``plant_scale`` is either ``"auto"`` (measured from the clouds) or a number.

What ``"auto"`` measures: the prior (last cycle's model of the whole plant); without a prior,
the observation, whose radius is multiplied by :data:`OBSERVATION_MARGIN`, since one or two
scans see only part of the plant. A cloud sparser than its size asks for (a seedling seen by a
depth camera, its points a pixel footprint apart) sets the scale by its spacing instead
(:func:`resolution_scale`), so no length of its planning is finer than its points. The table of
every length and its scale-1 value is in ``docs/planning.md`` ("One plant scale").
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from pydantic import Field

from tpvp.bounds import MAX_MAGNITUDE
from tpvp.data.readers import validate_points

__all__ = [
    "OBSERVATION_MARGIN",
    "PAPER_PLANT_RADIUS",
    "PlantScale",
    "check_plant_scale",
    "check_units",
    "plant_radius",
    "resolution_scale",
    "resolve_plant_scale",
]

#: Largest distance of the paper's normalised plant from its centroid, metres (scale 1).
PAPER_PLANT_RADIUS = 0.12
#: ``"auto"`` from an observation (no prior): its radius times this. The first scan of a plant
#: sees one side of it; on the benchmark's 6 plants x 3 initial views its radius is 80-124 % of
#: the whole plant's (median 95 %), so x 1.25 puts the lengths at 1.0-1.55 times the plant's
#: own scale: coarser, never finer, than a full model would give.
OBSERVATION_MARGIN = 1.25

#: A config field: ``"auto"`` or a positive number.
PlantScale = Union[Literal["auto"], Annotated[float, Field(gt=0, le=MAX_MAGNITUDE, allow_inf_nan=False)]]


def plant_radius(points: np.ndarray, name: str = "points") -> float:
    """Largest distance of ``points (N, 3)`` (metres) from their centroid, metres."""
    pts = validate_points(points, name)
    radius = float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).max())
    if not radius > 0:
        raise ValueError(f"{name} has zero extent (all points coincide); cannot measure its plant scale")
    return radius


def check_plant_scale(plant_scale: object) -> "float | str":
    """``plant_scale`` as ``"auto"`` or a positive float; ValueError naming it otherwise."""
    if isinstance(plant_scale, str) and plant_scale == "auto":
        return "auto"
    if isinstance(plant_scale, bool) or not isinstance(plant_scale, (int, float, np.floating, np.integer)):
        raise ValueError(f"plant_scale must be 'auto' or a positive number, got {plant_scale!r}")
    value = float(plant_scale)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"plant_scale must be 'auto' or a positive number, got {plant_scale!r}")
    return value


def resolve_plant_scale(plant_scale: "float | str", prior: np.ndarray | None,
                        observation: np.ndarray | None = None) -> float:
    """The plant scale as a number: ``plant_scale`` itself, or for ``"auto"`` the prior's radius
    / 0.12 m (without a prior: the observation's radius x :data:`OBSERVATION_MARGIN` / 0.12 m),
    at least the cloud's :func:`resolution_scale` (up to :data:`SPACING_CAP` times)."""
    value = check_plant_scale(plant_scale)
    if value != "auto":
        return value
    if prior is not None:
        return _at_least_its_spacing(plant_radius(prior, "prior") / PAPER_PLANT_RADIUS, prior)
    if observation is None:
        raise ValueError("plant_scale 'auto' needs a prior or an observation to measure")
    return _at_least_its_spacing(OBSERVATION_MARGIN * plant_radius(observation, "observation") / PAPER_PLANT_RADIUS,
                                 observation)


def _at_least_its_spacing(by_size: float, points: np.ndarray) -> float:
    """``by_size``, raised to the cloud's :func:`resolution_scale`, at most :data:`SPACING_CAP`
    times (a handful of scattered points is not a surface to plan finer or coarser on)."""
    return max(by_size, min(resolution_scale(points), SPACING_CAP * by_size))


#: The paper's surface voxel edge at scale 1, metres: a cloud sampled on the surface at this
#: spacing (times the scale) is as fine as the lengths of its scale.
PAPER_SPACING = 0.002
#: A cloud whose points lie more than this many surface voxels apart (median nearest-neighbour
#: distance) is coarser than its plant's size asks for: a depth camera's pixel footprint on a
#: seedling a few millimetres tall. Its lengths are then set by its spacing.
SPACING_MARGIN = 1.5
#: Points the spacing is measured on (an even sample).
SPACING_SAMPLE = 2000
#: The spacing raises the scale of a cloud's size at most this many times, and only for a cloud
#: of at least :data:`SPACING_MIN_POINTS` points.
SPACING_CAP = 2.5
SPACING_MIN_POINTS = 8


def resolution_scale(points: np.ndarray) -> float:
    """The plant scale a cloud's own sampling asks for: its median nearest-neighbour distance /
    (:data:`SPACING_MARGIN` x :data:`PAPER_SPACING`); 0 for fewer than :data:`SPACING_MIN_POINTS`
    points. A dense cloud (a voxel grid, a fused surface) gives less than its size's scale and
    changes nothing; a sparse one (a seedling seen from 0.4 m, its points a pixel footprint
    apart) keeps the voxels of the planning no finer than its points, so its surface stays
    closed."""
    from tpvp.neighbours import Neighbours

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < SPACING_MIN_POINTS:
        return 0.0
    sample = pts[:: max(1, len(pts) // SPACING_SAMPLE)]
    dist = Neighbours(pts).query(sample, k=2)[0].reshape(len(sample), 2)[:, 1]
    return float(np.median(dist)) / (SPACING_MARGIN * PAPER_SPACING)


#: Prior and observation of one plant whose extents differ by this factor or more (either way)
#: are in different units, when their point spacings differ the same way by at least
#: :data:`UNIT_SPACING_RATIO`. Genuine cycles stay far inside: a plant grows 1.5-3x between scans
#: and a partial scan is smaller than the whole prior (on the bundled pairs and their simulated
#: scans the extent ratio is 0.82-1.21; on the shared phenotrack3d maize series, seedling to
#: mature, scans three apart 0.46-0.89).
UNIT_EXTENT_RATIO = 5.0
#: ... and a unit change scales the spacing as much as the extent, where a change of sensor
#: (a raw scan against a fused model: 0.28-1.07 on the same pairs) moves the spacing alone.
UNIT_SPACING_RATIO = 2.0
#: The unit pairs a factor of 10, 100 or 1000 usually means.
_UNIT_PAIRS = {10: "millimetres vs centimetres", 100: "centimetres vs metres", 1000: "millimetres vs metres"}


def _extent(points: np.ndarray) -> float:
    """Diagonal of the 1st-99th percentile box, metres (a few outliers do not set it)."""
    low, high = np.percentile(points, [1, 99], axis=0)
    return float(np.linalg.norm(high - low))


def _spacing(points: np.ndarray) -> float:
    """Median nearest-neighbour distance (on an even sample), metres; 0 below 8 points."""
    return resolution_scale(points) * SPACING_MARGIN * PAPER_SPACING


def check_units(prior: np.ndarray, observation: np.ndarray) -> None:
    """Refuse a prior and an observation of one plant that are in different units.

    ``prior (N, 3)`` and ``observation (M, 3)`` should both be metres. When their extents (the
    diagonal of the 1st-99th percentile box) differ by :data:`UNIT_EXTENT_RATIO` or more and
    their point spacings (median nearest-neighbour distance) differ the same way by
    :data:`UNIT_SPACING_RATIO` or more, raises :class:`~tpvp.errors.InputError`
    ``unit_mismatch`` naming the likely factor (the power of ten nearest the extent ratio) and
    units, e.g. "the prior is about 100x the observation: centimetres vs metres?". ``details``:
    ``factor``, ``larger`` ("prior" or "observation"), ``extent_ratio`` and ``spacing_ratio``
    (prior / observation).
    """
    from tpvp.errors import InputError

    prior = validate_points(prior, "prior")
    observation = validate_points(observation, "observation")
    extents = _extent(prior), _extent(observation)
    if min(extents) <= 0:
        return
    ratio = extents[0] / extents[1]
    if 1.0 / UNIT_EXTENT_RATIO < ratio < UNIT_EXTENT_RATIO:
        return
    spacings = _spacing(prior), _spacing(observation)
    spacing_ratio = spacings[0] / spacings[1] if min(spacings) > 0 else None
    if spacing_ratio is not None and not (spacing_ratio >= UNIT_SPACING_RATIO if ratio > 1
                                          else spacing_ratio <= 1.0 / UNIT_SPACING_RATIO):
        return
    larger, smaller = ("prior", "observation") if ratio > 1 else ("observation", "prior")
    factor = int(10 ** min(3, max(1, round(abs(np.log10(ratio))))))
    spacing = "" if spacing_ratio is None else f", point spacing {spacing_ratio:.3g}x"
    raise InputError(
        f"the {larger} is about {factor}x the {smaller}: {_UNIT_PAIRS[factor]}? (extents {extents[0]:.4g} and "
        f"{extents[1]:.4g} for prior and observation{spacing}); send both clouds in metres",
        "unit_mismatch",
        {"factor": factor, "larger": larger, "extent_ratio": ratio, "spacing_ratio": spacing_ratio})
