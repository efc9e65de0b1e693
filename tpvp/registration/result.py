"""The outcome of one registration."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RegistrationResult"]


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of one registration.

    ``warped`` is the prior after the warp, ``(N, 3)`` float64 metres, in the input order.
    ``chamfer_before`` / ``chamfer_after``: symmetric Chamfer distance (mean of the two mean
    nearest-neighbour distances) between the (warped) prior and the observation, metres.
    ``converged`` says whether the warp had stopped improving: True when a stopping test ended
    the optimisation, or when the budget ended and the last outer iteration improved the best
    loss by less than ``checks.converged_tolerance``; False when it diverged or was still
    improving. ``low_confidence`` flags a warp that explains too little of the observation
    (``message`` says why).
    """

    warped: np.ndarray
    chamfer_before: float
    chamfer_after: float
    iterations: int
    seconds: float
    converged: bool
    low_confidence: bool
    message: str
    profile: str
    alignment: str = "warp"
    """Which candidate ``warped`` is: ``"warp"`` (the registration's own result), ``"rigid"``
    (the rigid ICP alignment) or ``"none"`` (the prior unchanged); see
    :func:`tpvp.registration.choose_alignment`."""
    alignment_scores: dict[str, float] | None = None
    """The ground-truth-free score of each candidate ``choose_alignment`` compared, metres."""
    confidence: float | None = None
    """How far the aligned prior can be trusted, in [0, 1]: the observation it explains, lowered
    where it is thicker than the observed surface (a ghosted prior);
    :func:`tpvp.registration.registration_confidence`. None where it was not measured."""
    thickness: float | None = None
    """The aligned prior's RMS offset from the observed surface where the observation saw it,
    metres (median over the observed patches)."""
