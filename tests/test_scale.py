"""One plant scale (tpvp.scale): what 'auto' measures, and planning invariant under scaling."""

import numpy as np
import pytest

from tpvp import nbv, viewspace
from tpvp.cycle import PlannerConfig, config_with_overrides, plan_cycle
from tpvp.data.series import bundled_series, series_pairs
from tpvp.metrics import surface_coverage
from tpvp.errors import InputError
from tpvp.scale import (OBSERVATION_MARGIN, check_plant_scale, check_units, plant_radius, resolution_scale,
                        resolve_plant_scale)
from tpvp.sim.camera import Camera
from tpvp.sim.scanner import GroundTruth, Scanner


def test_auto_is_the_prior_radius_over_the_paper_radius():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.arange(100) * 0.001] * 2), -1).reshape(-1, 2)  # 10 cm, 1 mm apart: s 0.58
    prior = np.column_stack([grid, np.zeros(len(grid))]) + rng.normal(scale=0.0001, size=(len(grid), 3))
    radius = float(np.linalg.norm(prior - prior.mean(0), axis=1).max())
    assert plant_radius(prior) == pytest.approx(radius, rel=1e-12)
    assert resolve_plant_scale("auto", prior) == pytest.approx(radius / 0.12, rel=1e-12)
    # without a prior: the observation's, with the documented margin
    assert resolve_plant_scale("auto", None, prior) == pytest.approx(OBSERVATION_MARGIN * radius / 0.12, rel=1e-12)
    assert resolve_plant_scale(2.5, prior) == 2.5


def test_a_cloud_sparser_than_its_size_asks_for_sets_the_scale_by_its_spacing():
    """A seedling's leaf seen from 0.4 m: its points lie a pixel footprint (0.7 mm) apart,
    several of its size's 2 mm x s voxels; 'auto' takes the scale its spacing asks for, so no
    planning voxel is finer than its points. A voxel grid at its own scale's voxel changes nothing."""
    u, v = np.meshgrid(np.arange(40) * 0.0007, np.arange(20) * 0.0007)
    leaf = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])  # a 28 x 14 mm leaf
    by_size = plant_radius(leaf) / 0.12
    assert resolution_scale(leaf) == pytest.approx(0.0007 / (1.5 * 0.002), rel=1e-9)
    assert by_size < resolution_scale(leaf) < 2.5 * by_size
    assert resolve_plant_scale("auto", leaf) == pytest.approx(0.0007 / 0.003, rel=1e-9)
    grid = np.stack(np.meshgrid(*[np.arange(100) * 0.001] * 2), -1).reshape(-1, 2)
    plate = np.column_stack([grid, np.zeros(len(grid))])  # 10 cm, 1 mm apart: s 0.58, its voxel 1.2 mm
    assert resolution_scale(plate) < plant_radius(plate) / 0.12
    assert resolve_plant_scale("auto", plate) == pytest.approx(plant_radius(plate) / 0.12, rel=1e-12)
    assert resolution_scale(leaf[:7]) == 0.0  # too few points to be a surface
    scattered = np.random.default_rng(0).uniform(0, 0.1, size=(300, 3))  # 300 points in a 10 cm box
    by_size = plant_radius(scattered) / 0.12
    assert resolution_scale(scattered) > 2.5 * by_size
    assert resolve_plant_scale("auto", scattered) == pytest.approx(2.5 * by_size, rel=1e-12)  # capped


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "big", True, None])
def test_bad_plant_scale_raises_naming_it(bad):
    with pytest.raises(ValueError, match="plant_scale"):
        check_plant_scale(bad)


@pytest.mark.parametrize("bad", [0, -0.5, "huge"])
def test_bad_plant_scale_in_the_config_names_the_field(bad):
    with pytest.raises(ValueError, match="plant_scale"):
        PlannerConfig(plant_scale=bad)


def test_stage_scale_knobs_are_refused_in_favour_of_plant_scale():
    with pytest.raises(ValueError, match="set plant_scale instead"):
        config_with_overrides({"inflation": {"scale": 2.0}})


def _plan_at(factor, pair, config):
    """The real tomato case with every input (clouds, view space, camera range, the simulated
    world) multiplied by ``factor``: its chosen views and measured coverage."""
    space = viewspace.hemisphere(radius=0.4 * factor)
    camera = Camera().scaled(factor)
    scanner = Scanner(GroundTruth.from_points(pair.current * factor, 0.002 * factor), camera=camera,
                      table=True, table_size=0.4 * factor)
    first = scanner.capture(space.get("17")).points
    second = nbv.prior_guided(pair.prior * factor, first, space, ["17"], camera=camera).view_id
    observation = np.vstack([first, scanner.capture(space.get(second)).points])
    plan = plan_cycle(pair.prior * factor, observation, space, visited=["17", second], config=config, camera=camera)
    seen = np.unique(np.concatenate([scanner.seen_voxels(space.get(i)) for i in ["17", second, *plan.view_ids]]))
    return second, plan, surface_coverage(seen, scanner.visibility(space))


def test_planning_is_invariant_under_a_uniform_scaling_of_all_inputs():
    pair = series_pairs(next(s for s in bundled_series() if s.name == "tomato"), last=1)[0]
    # one CP-SAT worker: the parallel portfolio breaks ties between equally small covers at random
    config = config_with_overrides({"profile": "fine", "visibility": {"table": True}, "setcover": {"num_workers": 1}})
    runs = {k: _plan_at(k, pair, config) for k in (0.25, 1.0, 10.0)}
    second, base, coverage = runs[1.0]
    assert base.plant_scale == pytest.approx(plant_radius(pair.prior) / 0.12, rel=1e-9)
    for k, (nbv_id, plan, cov) in runs.items():
        assert plan.plant_scale == pytest.approx(k * base.plant_scale, rel=1e-9)
        assert nbv_id == second
        assert len(plan.views) == len(base.views)
        # 0.25 is a power of two (every scaled coordinate is exact): the very same plan. x10
        # rounds differently at voxel boundaries: at most two views swapped.
        tolerance = 0 if k in (0.25, 1.0) else 4
        assert len(set(plan.view_ids) ^ set(base.view_ids)) <= tolerance
        assert plan.predicted_coverage == pytest.approx(base.predicted_coverage, abs=1e-3)
        assert cov == pytest.approx(coverage, abs=0.003)  # 0.3 percentage points


def _real_cycles():
    """(label, prior, observation) of every bundled pair: the whole current plant, and the
    scans of one or two views of it (a partial observation) as the simulator takes them."""
    space = viewspace.hemisphere(32)
    for series in bundled_series():
        for pair in series_pairs(series):
            yield pair.label, pair.prior, pair.current
            scanner = Scanner(GroundTruth.from_points(pair.current, 0.002), table=True)
            for views in (["17"], ["8"], ["21"], ["17", "8"]):
                scans = np.vstack([scanner.capture(space.get(v)).points for v in views])
                yield f"{pair.label} scans {'+'.join(views)}", pair.prior, scans


@pytest.fixture(scope="module")
def real_cycles():
    return list(_real_cycles())


def test_the_unit_check_passes_every_real_cycle(real_cycles):
    assert len(real_cycles) == 25
    for label, prior, observation in real_cycles:
        check_units(prior, observation)  # growth and partial scans are not a unit change
        check_units(observation, prior)  # nor is a plant that shrank as much (or a later prior)


@pytest.mark.parametrize("factor, units", [(10, "millimetres vs centimetres"), (100, "centimetres vs metres"),
                                           (1000, "millimetres vs metres")])
def test_a_prior_and_an_observation_in_other_units_are_refused_with_the_factor(real_cycles, factor, units):
    for label, prior, observation in real_cycles:
        for larger, (p, o) in (("prior", (prior * factor, observation)), ("observation", (prior, observation * factor))):
            smaller = "observation" if larger == "prior" else "prior"
            with pytest.raises(InputError, match=rf"^the {larger} is about {factor}x the {smaller}: {units}\?") as info:
                check_units(p, o)
            assert info.value.code == "unit_mismatch", label
            assert (info.value.details["factor"], info.value.details["larger"]) == (factor, larger)


def test_a_plan_in_mixed_units_fails_before_the_registration(real_cycles, monkeypatch):
    import tpvp.cycle.approximation as approximation

    label, prior, observation = real_cycles[0]
    monkeypatch.setattr(approximation, "register_prior", lambda *a, **k: pytest.fail("registered"))
    with pytest.raises(InputError, match="^the prior is about 100x the observation: centimetres vs metres"):
        approximation.approximate(prior * 100, observation)
