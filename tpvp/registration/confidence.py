"""How far a robot can trust a registered prior: does it explain the observation, and is it thin?

A prior fused from frames whose poses were off carries a displaced copy of every leaf (a ghost):
the registration can bend it onto the observation, but not thin it, and the set cover then has
to see the ghosts. Both failures are measured against the observation, without ground truth:

* ``explained``: the fraction of observation points with a warped-prior point within
  ``checks.overlap_distance`` (the warp reaches the observed surface);
* ``thickness``: where the observation saw the surface, how far the warped prior's points
  spread across the plane of the observed patch, about their own middle layer (RMS, median
  over the patches), metres. One surface gives about the sensor's noise, wherever the warp put
  it (how far it sits off the observation is the registration's fit, in ``chamfer_after``);
  ghost layers give their offsets.

``confidence = explained / (1 + (thickness / tolerance)^2)``, in [0, 1], with ``tolerance`` =
``checks.thickness_tolerance`` at the plant's scale.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tpvp.neighbours import Neighbours

from .config import RegistrationConfig
from .result import RegistrationResult

__all__ = ["Confidence", "registration_confidence", "with_confidence"]

#: Observation neighbours of each sampled observation point its normal is fitted to.
NORMAL_NEIGHBOURS = 12
#: A patch needs this many warped-prior points inside its cylinder to measure a spread.
MIN_PATCH_POINTS = 4
#: At most this many warped-prior points nearest a patch's centre are looked at.
PATCH_PRIOR_POINTS = 160
#: The thickness is measured on at most this many observed patches.
MAX_PATCHES = 4000


@dataclasses.dataclass(frozen=True)
class Confidence:
    """``confidence`` in [0, 1] with the two figures it is made of (see the module docstring)."""

    confidence: float
    explained: float
    thickness: float


def registration_confidence(warped: np.ndarray, observation: np.ndarray,
                            config: RegistrationConfig) -> Confidence:
    """The :class:`Confidence` of ``warped (N, 3)`` (the aligned prior) against ``observation
    (M, 3)``, metres; lengths from ``config.checks`` at ``config.scale``, measured on at most
    ``checks.metric_points`` random observation points (seeded by ``config.seed``)."""
    checks = config.checks
    rng = np.random.default_rng(config.seed + 2)
    warped = np.asarray(warped, dtype=np.float64)
    observation = np.asarray(observation, dtype=np.float64)
    sample = observation
    if checks.metric_points is not None and len(observation) > checks.metric_points:
        sample = observation[rng.choice(len(observation), checks.metric_points, replace=False)]
    prior_tree = Neighbours(warped)
    explained = float((prior_tree.query(sample)[0] < config.length(checks.overlap_distance)).mean())
    thickness = _thickness(warped, prior_tree, observation, sample, config, rng)
    tolerance = config.length(checks.thickness_tolerance)
    factor = 1.0 if not np.isfinite(thickness) else 1.0 / (1.0 + (thickness / tolerance) ** 2)
    return Confidence(confidence=float(explained * factor), explained=explained, thickness=thickness)


def with_confidence(result: RegistrationResult, observation: np.ndarray,
                    config: RegistrationConfig) -> RegistrationResult:
    """``result`` with its :func:`registration_confidence` against ``observation``, flagged
    ``low_confidence`` (and the message saying why) below ``checks.min_confidence``."""
    measured = registration_confidence(result.warped, observation, config)
    low = measured.confidence < config.checks.min_confidence
    message = result.message
    if low:
        message += f"; confidence {measured.confidence:.2f}: {measured.explained:.0%} of the observation explained"
        if np.isfinite(measured.thickness):
            message += f", the prior {1000 * measured.thickness:.2g} mm thick on the observed surface"
    thickness = measured.thickness if np.isfinite(measured.thickness) else None  # None: no patch measured it
    return dataclasses.replace(result, confidence=measured.confidence, thickness=thickness,
                               low_confidence=bool(result.low_confidence or low), message=message)


def _thickness(warped: np.ndarray, prior_tree: Neighbours, observation: np.ndarray,
               sample: np.ndarray, config: RegistrationConfig, rng: np.random.Generator) -> float:
    """Median over observed patches of the warped prior's RMS spread across the patch's plane,
    about its median offset (NaN where no patch holds enough prior points)."""
    checks = config.checks
    radius = config.length(checks.thickness_radius)
    depth = config.length(checks.thickness_depth)
    if len(sample) > MAX_PATCHES:
        sample = sample[rng.choice(len(sample), MAX_PATCHES, replace=False)]
    k = min(NORMAL_NEIGHBOURS, len(observation))
    _, index = Neighbours(observation).query(sample, k=k)
    index = np.asarray(index).reshape(len(sample), k)
    centres = observation[index].mean(axis=1)
    patch = observation[index] - centres[:, None, :]
    normals = np.linalg.eigh(np.einsum("pki,pkj->pij", patch, patch))[1][:, :, 0]
    # the warped prior's points in a cylinder of `radius` around each patch centre, `depth`
    # deep on both sides of the patch's plane
    count = min(PATCH_PRIOR_POINTS, len(warped))
    distance, near = prior_tree.query(centres, k=count, distance_upper_bound=float(np.hypot(radius, depth)))
    distance = np.asarray(distance).reshape(len(centres), count)
    near = np.asarray(near).reshape(len(centres), count)
    found = np.isfinite(distance)
    offset = warped[np.where(found, near, 0)] - centres[:, None, :]
    along = np.einsum("pki,pi->pk", offset, normals)
    lateral = np.einsum("pki,pki->pk", offset, offset) - along ** 2
    inside = found & (lateral <= radius ** 2) & (np.abs(along) <= depth)
    counts = inside.sum(axis=1)
    measured = counts >= MIN_PATCH_POINTS
    if not measured.any():
        return float("nan")
    along, inside, counts = along[measured], inside[measured], counts[measured]
    # the spread about the patch's own middle layer: a warp that sits a little off the observed
    # surface is one layer (its offset is the registration's fit), a ghosted prior is several
    masked = np.where(inside, along, np.nan)
    middle = np.nanmedian(masked, axis=1)
    spread = np.sqrt(np.nansum((masked - middle[:, None]) ** 2, axis=1) / counts)
    return float(np.median(spread))
