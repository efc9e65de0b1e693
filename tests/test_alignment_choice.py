"""Choosing between the warp, the rigid alignment and the prior as it is, without ground truth."""

import numpy as np
import pytest

from tpvp.cycle import PlannerConfig, register_prior
from tpvp.cycle.approximation import ALIGNMENT_FACTOR
from tpvp.registration import RegistrationResult, alignment_scores, choose_alignment, select_alignment


def _result(warped):
    return RegistrationResult(warped=warped, chamfer_before=1.0, chamfer_after=0.5, iterations=3,
                              seconds=0.1, converged=True, low_confidence=False, message="ok",
                              profile="default")


def _plant(rng, n=3000):
    """A stem and two leaves, 0.12 m tall."""
    t = rng.uniform(0, 1, n)
    stem = np.c_[0.002 * rng.normal(size=n // 3), 0.002 * rng.normal(size=n // 3), 0.12 * t[: n // 3]]
    u, v = rng.uniform(-1, 1, (2, n - n // 3))
    leaves = np.c_[0.05 * u, 0.015 * v, 0.08 + 0.02 * np.abs(u)]
    return np.vstack([stem, leaves])


def test_choice_rule_on_hand_made_scores():
    # the simplest candidate within the factor of the best wins
    assert choose_alignment({"none": 1.1e-3, "rigid": 1.3e-3, "warp": 0.75e-3}, factor=2.0) == "none"
    assert choose_alignment({"none": 15e-3, "rigid": 3.5e-3, "warp": 0.8e-3}, factor=2.0) == "warp"
    assert choose_alignment({"none": 15e-3, "rigid": 1.5e-3, "warp": 0.8e-3}, factor=2.0) == "rigid"
    assert choose_alignment({"none": 1.1e-3, "warp": 0.75e-3}, factor=1.0) == "warp"
    with pytest.raises(ValueError, match="factor"):
        choose_alignment({"warp": 1.0}, factor=0.5)
    with pytest.raises(ValueError, match="scores must name"):
        choose_alignment({"affine": 1.0}, factor=2.0)


def test_scores_are_the_mean_distance_of_the_observation_to_each_candidate():
    obs = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    cand = np.array([[0.0, 0.0, 0.5], [1.0, 0.0, 0.1], [5.0, 5.0, 5.0]])  # far point: not blamed
    assert alignment_scores(obs, {"warp": cand}) == {"warp": pytest.approx(0.3, abs=1e-12)}


def test_an_unchanged_plant_keeps_the_prior_and_a_grown_one_the_warp():
    rng = np.random.default_rng(3)
    prior = _plant(rng)
    seen = prior[:, 0] > 0  # the observation shows one side
    # unchanged plant: a warp that fits the seen side as well but bent the unseen side
    obs = prior[seen] + rng.normal(0, 3e-4, (seen.sum(), 3))
    warp = prior.copy()
    warp[~seen] += [0.0, 0.0, 0.01]
    kept = select_alignment(_result(warp), prior, obs, rigid=None, factor=ALIGNMENT_FACTOR)
    assert kept.alignment == "none"
    np.testing.assert_array_equal(kept.warped, prior)
    assert "kept the prior as it is" in kept.message and set(kept.alignment_scores) == {"none", "warp"}
    # grown plant: 25 % taller; the warp that found it explains the observation, the prior does not
    grown = prior * [1.0, 1.0, 1.25]
    obs = grown[seen] + rng.normal(0, 3e-4, (seen.sum(), 3))
    kept = select_alignment(_result(grown), prior, obs, rigid=prior + [0, 0, 0.01], factor=ALIGNMENT_FACTOR)
    assert kept.alignment == "warp" and kept.warped is grown and kept.message == "ok"


def test_the_planner_reports_its_choice_and_can_skip_it():
    rng = np.random.default_rng(4)
    prior = _plant(rng)
    obs = prior[prior[:, 0] > 0]
    chosen = register_prior(prior, obs, PlannerConfig(registration_choice=True), scale=1.0)
    # the observation is part of the prior itself: nothing to warp, the prior is kept
    assert chosen.alignment == "none" and chosen.alignment_scores["none"] == 0.0
    np.testing.assert_array_equal(chosen.warped, prior)
    plain = register_prior(prior, obs, PlannerConfig(), scale=1.0)  # off by default
    assert plain.alignment == "warp" and plain.alignment_scores is None
