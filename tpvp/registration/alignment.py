"""Choosing between the warp, the rigid alignment and the prior as it is, without ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.neighbours import Neighbours, symmetric_chamfer

from .result import RegistrationResult

__all__ = ["ALIGNMENTS", "alignment_scores", "choose_alignment", "select_alignment"]

#: The candidates :func:`choose_alignment` compares, fewest degrees of freedom first.
ALIGNMENTS = ("none", "rigid", "warp")


def alignment_scores(observation: np.ndarray, candidates: dict[str, np.ndarray]) -> dict[str, float]:
    """How well each candidate cloud explains ``observation (M, 3)``: the mean distance from
    each observation point to the candidate's nearest point, metres.

    One-sided on purpose: the observation shows only part of the plant, so a candidate is not
    blamed for surface the observation never saw. No ground truth is needed.
    """
    observation = validate_points(observation, "observation")
    out = {}
    for name, cloud in candidates.items():
        cloud = validate_points(cloud, f"candidates[{name!r}]")
        out[name] = float(Neighbours(cloud).query(observation)[0].mean())
    return out


def choose_alignment(scores: dict[str, float], *, factor: float) -> str:
    """The candidate with the fewest degrees of freedom (order :data:`ALIGNMENTS`) whose score
    is at most ``factor`` times the best score.

    A warp always fits the observation at least as well as the prior it bends. Where the plant
    grew, the prior as it is lies several times farther from the observation than the warp;
    where it barely changed the two are close, and the warp's better fit of the observed part
    can come with unobserved parts moved the wrong way, so the simpler candidate is kept.
    """
    if not factor >= 1.0:
        raise ValueError(f"factor must be >= 1, got {factor!r}")
    unknown = sorted(set(scores) - set(ALIGNMENTS))
    if unknown or not scores:
        raise ValueError(f"scores must name some of {ALIGNMENTS}, got {sorted(scores)}")
    best = min(scores.values())
    return next(name for name in ALIGNMENTS if name in scores and scores[name] <= factor * best)


def select_alignment(result: RegistrationResult, prior: np.ndarray, observation: np.ndarray, *,
                     rigid: np.ndarray | None, factor: float) -> RegistrationResult:
    """``result`` (a warp of ``prior`` onto ``observation``), or the rigid alignment ``rigid``
    ``(N, 3)`` (None: not a candidate) or the unchanged prior where :func:`choose_alignment`
    prefers them; the returned result says which in ``alignment`` and carries the scores."""
    candidates = {"none": np.asarray(prior, dtype=np.float64), "warp": result.warped}
    if rigid is not None:
        candidates["rigid"] = np.asarray(rigid, dtype=np.float64)
    scores = alignment_scores(observation, candidates)
    choice = choose_alignment(scores, factor=factor)
    if choice == "warp":
        return dataclasses.replace(result, alignment="warp", alignment_scores=scores)
    warped = candidates[choice]
    word = "the prior as it is" if choice == "none" else "the rigid alignment"
    return dataclasses.replace(
        result, warped=warped, alignment=choice, alignment_scores=scores,
        chamfer_after=symmetric_chamfer(warped, observation),
        message=f"{result.message}; kept {word}: its mean distance to the observation is within "
                f"{factor:g} x the warp's ({1000 * scores[choice]:.3g} against "
                f"{1000 * scores['warp']:.3g} mm)",
    )
