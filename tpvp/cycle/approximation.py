"""Steps 1-2 of a cycle: register the prior onto the observation and inflate it -> P~+.

:func:`approximate` returns an :class:`Approximation`, the cloud a plan is made on
(:func:`tpvp.cycle.plan.plan_on_approximation`). :func:`register_prior` is the registration step
alone, as ``registration_mode`` says; :func:`restored_registration` reads a stored one back.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.inflation import inflate
from tpvp.registration import RegistrationResult, register, rigid_icp, select_alignment, with_confidence
from tpvp.scale import check_units

from .config import PlannerConfig, plant_scale_of, scaled

__all__ = ["ALIGNMENT_FACTOR", "Approximation", "MIN_OBSERVED_POINTS", "RIGID_ICP_MAX_DISTANCE", "approximate",
           "register_and_inflate", "register_prior", "restored_registration"]

#: Correspondence cut-off of the rigid-ICP ablation, metres at plant scale 1.
RIGID_ICP_MAX_DISTANCE = 0.02

#: ``registration_choice``: a simpler alignment is kept when its mean distance to the observation
#: is at most this many times the best candidate's.
ALIGNMENT_FACTOR = 2.0

#: An observation of fewer points than a registration needs but at least this many (a seedling a
#: few pixels wide) keeps the prior as it is; with fewer it is no observation and is refused.
MIN_OBSERVED_POINTS = 3


def register_prior(prior: np.ndarray, observation: np.ndarray, config: PlannerConfig, *,
                   scale: float) -> RegistrationResult:
    """Align ``prior (N, 3)`` to ``observation (M, 3)`` as ``config.registration_mode`` says, with
    every length at plant scale ``scale`` ('none', or an observation of :data:`MIN_OBSERVED_POINTS` or
    more but fewer points than a registration needs: the prior as it is, its Chamfer measured; the
    latter flagged low_confidence)."""
    config = scaled(config, scale)
    return with_confidence(_aligned(prior, observation, config, scale), observation, config.registration)


def _aligned(prior: np.ndarray, observation: np.ndarray, config: PlannerConfig, scale: float) -> RegistrationResult:
    if config.registration_mode == "rigid":
        return rigid_icp(prior, observation, max_distance=RIGID_ICP_MAX_DISTANCE * scale)
    needed = config.registration.checks.min_observation_points
    if config.registration_mode == "none" or MIN_OBSERVED_POINTS <= len(observation) < needed:
        from tpvp.metrics import chamfer_distance

        cd = float(chamfer_distance(prior, observation))
        small = config.registration_mode != "none"
        message = (f"the observation has {len(observation)} points, fewer than the {needed} a registration needs "
                   "(a plant a few pixels wide?): the prior is kept as it is") if small else "registration_mode is none"
        return RegistrationResult(warped=np.asarray(prior, dtype=np.float64), chamfer_before=cd, chamfer_after=cd,
                                  iterations=0, seconds=0.0, converged=True, low_confidence=small,
                                  message=message, profile="none" if not small else config.registration.name,
                                  alignment="none")
    result = register(prior, observation, config=config.registration)
    if not config.registration_choice:
        return result
    rigid = rigid_icp(prior, observation, max_distance=RIGID_ICP_MAX_DISTANCE * scale)
    return select_alignment(result, prior, observation, rigid=rigid.warped,
                            factor=ALIGNMENT_FACTOR)


@dataclass(frozen=True, eq=False)
class Approximation:
    """Steps 1-2 of a cycle (:func:`approximate`): the aligned, inflated prior P~+.

    Attributes:
        registration: The registration used (None without a prior). In ``registration_mode``
            'none' it is the prior as it is, its Chamfer distance measured.
        points: (K, 3) float64 the approximation P~+ a plan is made on, metres (the observation
            alone without a prior; the aligned prior P~ alone when ``inflate`` is off).
        plant_scale: The plant scale s every length of this cycle is multiplied by.
        seconds: Wall-clock seconds of ``registration``, ``inflation`` and their ``total``.
        flags: "no_prior" or "registration_low_confidence" where they apply.
    """

    registration: RegistrationResult | None
    points: np.ndarray
    plant_scale: float
    seconds: dict[str, float]
    flags: tuple[str, ...] = ()

    def summary(self) -> dict:
        """The registration's figures as plain, JSON-ready data (what a stored registration
        keeps besides its clouds; :func:`restored_registration` reads it back)."""
        reg = self.registration
        if reg is None:
            raise ValueError("an approximation without a prior has no registration to summarise")
        return {"chamfer_before": float(reg.chamfer_before), "chamfer_after": float(reg.chamfer_after),
                "iterations": int(reg.iterations), "converged": bool(reg.converged),
                "low_confidence": bool(reg.low_confidence), "message": str(reg.message or "") or None,
                "profile": reg.profile, "alignment": reg.alignment,
                "confidence": None if reg.confidence is None else float(reg.confidence),
                "thickness": None if reg.thickness is None else float(reg.thickness),
                "seconds": {k: float(v) for k, v in self.seconds.items()}, "plant_scale": float(self.plant_scale)}


def restored_registration(summary: Mapping, warped: np.ndarray) -> RegistrationResult:
    """The registration of an :meth:`Approximation.summary` and its warped prior ``(N, 3)``
    metres, so that a later cycle plans on it without registering again."""
    return RegistrationResult(
        warped=np.asarray(warped, dtype=np.float64), chamfer_before=float(summary["chamfer_before"]),
        chamfer_after=float(summary["chamfer_after"]), iterations=int(summary["iterations"]),
        seconds=float(summary.get("seconds", {}).get("registration", 0.0)), converged=bool(summary["converged"]),
        low_confidence=bool(summary["low_confidence"]), message=summary.get("message") or "",
        profile=summary.get("profile") or "stored", alignment=summary.get("alignment") or "warp",
        confidence=summary.get("confidence"), thickness=summary.get("thickness"))


def approximate(prior: np.ndarray | None, observation: np.ndarray, config: PlannerConfig | None = None, *,
                registration: RegistrationResult | None = None) -> Approximation:
    """Register ``prior (N, 3)`` onto ``observation (M, 3)`` (metres) and inflate: steps 1-2.

    ``prior`` None is a plant's first planned cycle: the observation alone is planned on
    (flagged "no_prior"). ``registration``, one already computed for this prior and observation,
    skips the registration. ``config`` defaults to ``PlannerConfig()``. A prior and an
    observation in different units raise :class:`~tpvp.errors.InputError` ``unit_mismatch``
    (:func:`tpvp.scale.check_units`) before any registration work.
    """
    config = config or PlannerConfig()
    observation = validate_points(observation, "observation")
    prior = None if prior is None else validate_points(prior, "prior")
    if prior is not None and registration is None:
        check_units(prior, observation)
    scale = plant_scale_of(config, prior, observation, registration)
    t0 = time.perf_counter()
    # 1. Registration of the prior onto the observation -> P~.
    if registration is None and prior is not None:
        registration = register_prior(prior, observation, config, scale=scale)
    t1 = time.perf_counter()
    # 2. Inflation -> P~+ = P~ u Q u I (the ablation keeps P~ alone).
    if registration is None:
        points = observation
    elif config.inflate:
        points = inflate(registration.warped, observation, config=scaled(config, scale).inflation).approximation
    else:
        points = registration.warped
    t2 = time.perf_counter()
    flags = ("no_prior",) if registration is None else (
        ("registration_low_confidence",) if registration.low_confidence else ())
    return Approximation(registration, np.asarray(points, dtype=np.float64), scale,
                         {"registration": t1 - t0, "inflation": t2 - t1, "total": t2 - t0}, flags)


def register_and_inflate(prior: np.ndarray, observation: np.ndarray,
                         config: PlannerConfig | None = None) -> Approximation:
    """:func:`approximate` of a plant with a prior (the name the earlier releases used)."""
    return approximate(validate_points(prior, "prior"), observation, config)
