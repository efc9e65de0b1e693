"""The named presets: PlannerConfig() is preset ``fine``; the others, and the registration's
``released``, are YAML files holding only what differs from the defaults."""

import tomllib
from pathlib import Path

import pytest

from tpvp.cycle import PROFILES, PlannerConfig, config_with_overrides, get_profile
from tpvp.cycle.config import _PRESETS as PLANNER_PRESETS
from tpvp.registration import PROFILES as REGISTRATION_PROFILES
from tpvp.registration import RegistrationConfig
from tpvp.registration import get_profile as registration_profile
from tpvp.registration.config import _PRESETS as REGISTRATION_PRESETS

ROOT = Path(__file__).resolve().parents[1]


def test_the_default_is_preset_fine_and_the_names_are_kept():
    assert PROFILES == ("closed_loop", "few_views", "fine", "paper")
    assert get_profile("fine") == PlannerConfig() == config_with_overrides(None)
    assert REGISTRATION_PROFILES == ("default", "released")
    assert registration_profile("default") == RegistrationConfig(name="default") == PlannerConfig().registration


def test_each_preset_is_the_default_with_its_settings():
    default = PlannerConfig()

    def with_(visibility=None, setcover=None, **fields):
        return default.model_copy(update={
            "visibility": default.visibility.model_copy(update=visibility or {}),
            "setcover": default.setcover.model_copy(update=setcover or {}), **fields})

    assert (default.visibility.voxel_size, default.setcover.target_coverage) == (0.002, 0.995)
    assert get_profile("paper") == with_({"voxel_size": 0.004}, {"target_coverage": 1.0})
    assert get_profile("closed_loop") == with_(setcover={"target_coverage": 0.99}, replan_fraction=0.5)
    assert get_profile("few_views") == with_({"grid_shifts": 4}, {"target_coverage": 0.99})


def test_released_is_the_released_codes_solver():
    released = registration_profile("released")
    assert released.name == "released"
    assert (released.loss.correspondences, released.loss.chamfer_samples, released.loss.laplacian_acts,
            released.loss.max_prior_points) == ("sampled", 1000, False, None)
    opt = released.optimiser
    assert (opt.method, opt.iterations, opt.learning_rate, opt.lr_decay, opt.loss_tolerance,
            opt.relative_tolerance, opt.coarse_iterations) == ("adam", 300, 0.001, 0.999, 1e-7, 0.0, 0)
    assert released.graph == RegistrationConfig().graph and released.checks == RegistrationConfig().checks


def _leaves(settings: dict, prefix: tuple = ()):
    for key, value in settings.items():
        if isinstance(value, dict):
            yield from _leaves(value, (*prefix, key))
        else:
            yield (*prefix, key), value


@pytest.mark.parametrize("presets, default", [(PLANNER_PRESETS, PlannerConfig()),
                                              (REGISTRATION_PRESETS, RegistrationConfig())])
def test_a_preset_file_holds_only_what_differs_from_the_defaults(presets, default):
    names = [n for n in presets.names if n != presets.default]
    assert names
    for name in names:
        settings = presets.settings(name)
        assert settings, name
        for path, value in _leaves(settings):
            base = default.model_dump()
            for key in path:
                base = base[key]
            assert value != base, (name, path)


def test_an_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"name must be one of \['closed_loop', 'few_views', 'fine', 'paper'\], "
                                         r"got 'turbo'"):
        get_profile("turbo")
    with pytest.raises(ValueError, match=r"name must be one of \['default', 'released'\], got 'fast'"):
        registration_profile("fast")
    with pytest.raises(ValueError, match="profile name"):
        config_with_overrides({"profile": ["paper"]})


def test_the_preset_files_are_package_data():
    """A wheel ships what ``[tool.setuptools.package-data]`` names: every preset file must match."""
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for package in ("tpvp.cycle", "tpvp.registration"):
        folder = ROOT.joinpath(*package.split("."))
        files = sorted(folder.glob("presets/*.yaml"))
        assert files, package
        shipped = {p for pattern in package_data.get(package, []) for p in folder.glob(pattern)}
        assert set(files) <= shipped, package
