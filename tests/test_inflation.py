"""Inflation: hand-made clouds with known answers, and the fast path against a naive filter."""

import numpy as np
import pytest

from tpvp.inflation import InflationConfig, candidate_grid, inflate


def naive_inflation(warped, observation, config):
    """Every grid point of the grown box, filtered by brute-force distances."""
    grid = candidate_grid(observation, config.length(config.grid), config.length(config.margin))
    d_obs = np.linalg.norm(grid[:, None] - observation[None], axis=2).min(axis=1)
    d_prior = np.linalg.norm(grid[:, None] - warped[None], axis=2).min(axis=1)
    return grid[(d_obs < config.length(config.near)) & (d_prior > config.length(config.far))]


def as_set(points, grid=0.004):
    return {tuple(k) for k in np.rint(points / grid).astype(int)}


def test_single_observed_point_far_from_prior_adds_its_grid_point():
    warped = np.array([[0.1, 0.1, 0.1]])
    observation = np.array([[0.001, 0.0, 0.0]])  # 1 mm from grid point 0; 3 mm from (0.004, 0, 0)
    result = inflate(warped, observation)
    np.testing.assert_allclose(result.points, [[0.0, 0.0, 0.0]])
    assert len(result.approximation) == 3
    np.testing.assert_allclose(result.approximation, np.vstack([warped, observation, result.points]))


def test_nothing_is_added_where_the_prior_explains_the_scan():
    line = np.column_stack([np.linspace(0, 0.05, 60), np.zeros(60), np.zeros(60)])
    result = inflate(line, line + [0.0, 0.001, 0.0])
    assert result.points.shape == (0, 3)
    # the observation is part of the approximation all the same
    assert len(result.approximation) == 2 * len(line)


def test_growth_beyond_the_prior_is_added_exactly():
    # prior: stem along x up to 0.04 m; scan: the stem grown to 0.08 m
    warped = np.column_stack([np.linspace(0, 0.04, 41), np.zeros(41), np.zeros(41)])
    observation = np.column_stack([np.linspace(0, 0.08, 81), np.zeros(81), np.zeros(81)])
    result = inflate(warped, observation)
    # grid points on the axis with x > 0.04 + 0.005 (far from the prior's tip), up to 0.08
    expected = {(i, 0, 0) for i in range(12, 21)}
    assert as_set(result.points) == expected


def test_fast_path_matches_naive_filter_on_random_clouds():
    rng = np.random.default_rng(7)
    warped = rng.uniform(-0.03, 0.03, size=(300, 3))
    observation = np.vstack([warped[:150] + rng.normal(scale=0.002, size=(150, 3)),
                             rng.uniform(0.03, 0.05, size=(100, 3))])
    for config in (InflationConfig(), InflationConfig(near=0.009, far=0.002), InflationConfig(scale=2.0)):
        fast = inflate(warped, observation, config=config).points
        slow = naive_inflation(warped, observation, config)
        grid = config.length(config.grid)
        assert as_set(fast, grid) == as_set(slow, grid)
        assert len(fast) == len(slow)


def test_scale_scales_the_result():
    rng = np.random.default_rng(8)
    warped = rng.uniform(-0.03, 0.03, size=(200, 3))
    observation = rng.uniform(-0.03, 0.06, size=(200, 3))
    small = inflate(warped, observation).points
    big = inflate(6.25 * warped, 6.25 * observation, config=InflationConfig(scale=6.25)).points
    assert as_set(small) == as_set(big, 0.004 * 6.25)


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="observation"):
        inflate(np.zeros((3, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="warped"):
        inflate(np.full((3, 3), np.nan), np.zeros((3, 3)))
