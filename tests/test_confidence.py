"""Registration confidence: a thin prior on the observed surface is trusted, a ghosted one is not."""

import numpy as np
import pytest

from tpvp.registration import RegistrationConfig, RegistrationResult, registration_confidence, with_confidence


def sheet(n, rng, offset=0.0):
    """Points on a gently curved 8 cm sheet z = 0.01 sin(x / 0.03), moved ``offset`` m along z."""
    xy = rng.uniform(-0.04, 0.04, size=(n, 2))
    return np.column_stack([xy, 0.01 * np.sin(xy[:, 0] / 0.03) + offset])


@pytest.fixture
def observation():
    return sheet(6000, np.random.default_rng(0))


def test_a_prior_on_the_observed_surface_is_thin_and_trusted(observation):
    prior = sheet(6000, np.random.default_rng(1))
    measured = registration_confidence(prior, observation, RegistrationConfig())
    assert measured.explained == 1.0
    assert measured.thickness < 0.0002
    assert measured.confidence > 0.95


def test_ghost_layers_measure_their_offsets_and_lower_the_confidence(observation):
    rng = np.random.default_rng(2)
    ghosted = np.vstack([sheet(6000, rng, offset) for offset in (-0.002, 0.0, 0.002)])
    measured = registration_confidence(ghosted, observation, RegistrationConfig())
    # three equal layers at -2, 0, +2 mm: RMS offset sqrt(8/3) mm
    assert measured.thickness == pytest.approx(np.sqrt(8 / 3) * 1e-3, rel=0.1)
    assert measured.explained == 1.0
    assert measured.confidence < 0.3


def test_lengths_follow_the_plant_scale(observation):
    rng = np.random.default_rng(3)
    ghosted = np.vstack([sheet(6000, rng, offset) for offset in (-0.002, 0.0, 0.002)])
    small = registration_confidence(ghosted, observation, RegistrationConfig()).confidence
    large = registration_confidence(ghosted, observation, RegistrationConfig(scale=4.0)).confidence
    assert large > 0.85 > small  # 1.6 mm is thin for a plant four times larger


def test_a_prior_far_from_the_observation_explains_nothing(observation):
    prior = sheet(6000, np.random.default_rng(4)) + [0.0, 0.0, 0.05]
    measured = registration_confidence(prior, observation, RegistrationConfig())
    assert measured.explained == 0.0
    assert measured.confidence == 0.0


def test_with_confidence_flags_a_ghosted_prior(observation):
    rng = np.random.default_rng(5)
    ghosted = np.vstack([sheet(6000, rng, offset) for offset in (-0.003, 0.0, 0.003)])
    result = RegistrationResult(warped=ghosted, chamfer_before=0.001, chamfer_after=0.001, iterations=1,
                                seconds=0.0, converged=True, low_confidence=False, message="ok", profile="default")
    flagged = with_confidence(result, observation, RegistrationConfig())
    assert flagged.low_confidence and flagged.confidence < 0.25
    assert "thick on the observed surface" in flagged.message
    clean = with_confidence(result.__class__(**{**result.__dict__, "warped": sheet(6000, rng)}),
                            observation, RegistrationConfig())
    assert not clean.low_confidence and clean.message == "ok"


def test_a_thin_prior_a_little_off_the_observed_surface_is_one_layer(observation):
    """A warp that sits 1.5 mm off the observed surface is the registration's fit, not a ghost."""
    shifted = sheet(6000, np.random.default_rng(6), offset=0.0015)
    measured = registration_confidence(shifted, observation, RegistrationConfig())
    assert measured.thickness < 0.0002 and measured.confidence > 0.95


def test_a_thickness_no_patch_measures_is_none_and_the_result_stays_json_ready():
    import json

    observation = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [0.0, 0.001, 0.0]])
    prior = observation + [0.0, 0.0, 0.0005]  # three points: no patch holds four prior points
    result = RegistrationResult(warped=prior, chamfer_before=0.001, chamfer_after=0.001, iterations=1,
                                seconds=0.0, converged=True, low_confidence=False, message="ok", profile="default")
    measured = with_confidence(result, observation, RegistrationConfig())
    assert measured.thickness is None and measured.confidence == 1.0
    json.dumps({"confidence": measured.confidence, "thickness": measured.thickness}, allow_nan=False)
