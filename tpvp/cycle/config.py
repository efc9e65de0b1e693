"""Settings of one planning cycle: :class:`PlannerConfig` (one sub-model per stage), the first
cycle's :class:`FirstCycleConfig`, and the named presets.

``PlannerConfig()`` is what the library, the service, the SDK and the simulator plan with when
no config is given (the preset name ``fine``). The other presets are YAML files in
``tpvp/cycle/presets/``, each holding only the settings that differ from ``PlannerConfig()``:
``paper`` (the paper's values), ``closed_loop`` and ``few_views``. :func:`get_profile` reads them
by name; :func:`config_with_overrides` merges a partial, nested dict onto one.
"""

from __future__ import annotations

from functools import cache
from typing import Literal, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from tpvp.bounds import MAX_COUNT, MAX_MAGNITUDE, MIN_GRID_M
from tpvp.inflation import InflationConfig
from tpvp.path import PathConfig
from tpvp.presets import Presets
from tpvp.registration import RegistrationConfig, RegistrationResult
from tpvp.registration import get_profile as registration_profile
from tpvp.scale import PlantScale, resolve_plant_scale
from tpvp.setcover import SetCoverConfig
from tpvp.visibility import VisibilityConfig

__all__ = ["FirstCycleConfig", "PROFILES", "PlannerConfig", "config_with_overrides", "get_profile",
           "merge_settings", "plant_scale_of", "scaled"]


class FirstCycleConfig(BaseModel):
    """The first cycle of a plant (no prior yet): next-best views by information gain."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant_scale: PlantScale = Field(
        "auto", description="Plant scale s of the first cycle's lengths (voxel_size and margin "
        "are the values at s = 1): a number, or 'auto' = the initial scan's largest distance "
        "from its centroid x 1.25 / 0.12 m, computed once per cycle (tpvp.scale)."
    )
    gain_threshold: float = Field(
        0.001, ge=0, le=MAX_MAGNITUDE, description="Stop when the best view's information gain (unknown voxels "
        "it would reveal) falls below this fraction of the first next-best view's gain, which "
        "counts the whole unknown box around the plant."
    )
    max_views: int = Field(
        20, ge=1, le=MAX_COUNT, description="View budget of the first cycle, initial view included."
    )
    voxel_size: float = Field(
        0.004, ge=MIN_GRID_M, le=MAX_MAGNITUDE, description="Occupancy voxel edge of the gain, metres at plant scale 1."
    )
    margin: float = Field(
        0.02, ge=0, le=MAX_MAGNITUDE, description="The occupancy map covers the observation's box grown by this, "
        "metres at plant scale 1."
    )


class PlannerConfig(BaseModel):
    """All settings of one planning cycle, one sub-model per stage; the defaults are the
    settings the product plans with (preset ``fine``; ``get_profile("paper")`` gives the
    paper's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant_scale: PlantScale = Field(
        "auto", description="Plant scale s: every length of every stage is its value here (for "
        "a plant of 0.12 m radius) times s. A number, or 'auto' = the prior's largest distance "
        "from its centroid / 0.12 m (without a prior: the observation's x 1.25)."
    )
    registration: RegistrationConfig = Field(
        default_factory=lambda: registration_profile("default"),
        description="Non-rigid registration (Sec. III-A).",
    )
    registration_mode: Literal["nonrigid", "rigid", "none"] = Field(
        "nonrigid", description="'nonrigid': embedded deformation (the method); 'rigid': ICP "
        "only (the rigid-prior ablation); 'none': the prior as it is."
    )
    registration_choice: bool = Field(
        False, description="With 'nonrigid': keep the warp only where it explains the observation "
        "clearly better than the rigid alignment and the prior as it is (one-sided distance of the "
        "observation to each; tpvp.registration.choose_alignment), else the simpler one; the "
        "registration result's `alignment` says which."
    )
    inflation: InflationConfig = Field(
        default_factory=InflationConfig, description="Growth inflation (Sec. III-B)."
    )
    inflate: bool = Field(
        True, description="Inflate the aligned prior. False is the paper's ablation: only the "
        "aligned prior P~ is kept for the set covering (Table II)."
    )
    visibility: VisibilityConfig = Field(
        default_factory=VisibilityConfig, description="Surface voxels and ray casting (Sec. III-B)."
    )
    setcover: SetCoverConfig = Field(
        default_factory=SetCoverConfig, description="Set covering ILP (Sec. III-B)."
    )
    path: PathConfig = Field(default_factory=PathConfig, description="Global path (Sec. III).")
    first_cycle: FirstCycleConfig = Field(
        default_factory=FirstCycleConfig, description="Strategy for a plant with no prior."
    )
    replan_fraction: float | None = Field(
        None, gt=0, lt=1, description="Closed loop within a cycle: capture this fraction of the "
        "plan's views (rounded up, in path order; the plan's `replan_after`), then plan again from "
        "every scan so far; a plan of at most 2 views is captured whole. None: capture "
        "the whole plan (the paper's single plan per cycle)."
    )

    @model_validator(mode="after")
    def _one_scale(self) -> "PlannerConfig":
        for section in ("registration", "inflation"):
            if getattr(self, section).scale != 1.0:
                raise ValueError(f"config.{section}.scale is set from plant_scale; set plant_scale instead")
        return self


def plant_scale_of(config: PlannerConfig, prior: np.ndarray | None, observation: np.ndarray | None = None,
                   registration: RegistrationResult | None = None) -> float:
    """The plant scale of one cycle as a number: ``config.plant_scale``, or for ``"auto"`` the
    prior's (no prior but a registration: its warped prior's; neither: the observation's, with
    the margin of :func:`tpvp.scale.resolve_plant_scale`)."""
    reference = prior if prior is not None or registration is None else registration.warped
    return resolve_plant_scale(config.plant_scale, reference, observation)


def scaled(config: PlannerConfig, scale: float) -> PlannerConfig:
    """``config`` with the registration's and inflation's lengths multiplied by ``scale`` (their
    ``scale`` fields); the other stages' lengths are multiplied where they are used."""
    return config.model_copy(update={
        "plant_scale": float(scale),
        "registration": config.registration.model_copy(update={"scale": float(scale)}),
        "inflation": config.inflation.model_copy(update={"scale": float(scale)}),
    })


_PRESETS = Presets(__package__, default="fine")

#: The preset names :func:`get_profile` knows: ``fine`` (``PlannerConfig()`` itself) and one per
#: YAML file in ``tpvp/cycle/presets/``.
PROFILES: tuple[str, ...] = _PRESETS.names


def get_profile(name: str) -> PlannerConfig:
    """The named preset (one of :data:`PROFILES`): ``PlannerConfig()`` with the preset's
    settings merged in (``fine``: none)."""
    return _profile(_PRESETS.check(name))


@cache
def _profile(name: str) -> PlannerConfig:
    return PlannerConfig.model_validate(merge_settings(PlannerConfig().model_dump(), _PRESETS.settings(name),
                                                       f"preset {name}"))


def merge_settings(base: dict, overrides: Mapping, path: str = "config") -> dict:
    """``base`` with ``overrides`` merged in recursively; an unknown key raises ValueError."""
    out = dict(base)
    for key, value in overrides.items():
        if key not in base:
            raise ValueError(f"{path}.{key} is not a known setting")
        if isinstance(value, dict) and isinstance(base[key], dict):
            out[key] = merge_settings(base[key], value, f"{path}.{key}")
        else:
            out[key] = value
    return out


def config_with_overrides(overrides: Mapping | None, *, base: PlannerConfig | None = None) -> PlannerConfig:
    """A :class:`PlannerConfig` from a partial, nested dict of overrides (validated).

    A top-level ``"profile"`` key (one of :data:`PROFILES`) picks the :func:`get_profile`
    preset the other overrides are merged onto; without it they go onto ``base`` (default
    ``PlannerConfig()``). Unknown keys raise :class:`ValueError`; invalid values raise
    pydantic's ``ValidationError`` (a ``ValueError`` too).
    """
    overrides = dict(overrides or {})
    profile = overrides.pop("profile", None)
    if profile is not None and not isinstance(profile, str):
        raise ValueError(f"config.profile must be a profile name, got {profile!r}")
    if profile is not None:
        base = get_profile(profile)
    base = base or PlannerConfig()
    if not overrides:
        return base
    return PlannerConfig.model_validate(merge_settings(base.model_dump(), overrides))
