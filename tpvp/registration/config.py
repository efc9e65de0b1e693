"""Settings of the embedded-deformation registration, one sub-model per stage, and the profiles.

The defaults are the paper's model (Sec. III-A: 0.004 m nodes, K_a = 4, loss weights 1.0 / 0.1 /
0.01) solved by the project's solver; ``RegistrationConfig()`` is the ``default`` profile, and the
other profiles (``released``) are YAML files in ``tpvp/registration/presets/`` holding what differs
from it (:func:`get_profile`). All lengths are metres for a plant of 0.12 m radius (plant scale 1)
and are multiplied by ``RegistrationConfig.scale``, which the planner sets from its
``plant_scale`` (:mod:`tpvp.scale`).
"""

from __future__ import annotations

from functools import cache
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from tpvp.bounds import MAX_COUNT, MAX_ITERATIONS, MAX_MAGNITUDE, MAX_WORKERS, MIN_GRID_M
from tpvp.presets import Presets

__all__ = ["GraphConfig", "LossConfig", "OptimiserConfig", "ChecksConfig", "RegistrationConfig",
           "PROFILES", "get_profile"]

_FROZEN = ConfigDict(frozen=True, extra="forbid")


class GraphConfig(BaseModel):
    """The deformation graph: nodes, node edges and point anchors (eq. (1))."""

    model_config = _FROZEN

    node_voxel: float = Field(
        0.004, ge=MIN_GRID_M, le=MAX_MAGNITUDE,
        description="Voxel size of the node down-sampling n_j, metres (Sec. III-A)."
    )
    graph_k: int = Field(8, ge=1, le=MAX_MAGNITUDE, description="k of the k-NN node graph (edges, ARAP term).")
    anchors: int = Field(4, ge=1, le=MAX_MAGNITUDE, description="K_a, nodes each point is attached to.")
    anchor_sigma: float = Field(
        0.006, gt=0, le=MAX_MAGNITUDE,
        description="Gaussian anchor kernel w_ij ~ exp(-d^2/sigma^2), metres (1.5 x 0.004)."
    )


class LossConfig(BaseModel):
    """The loss L = l_arap L_arap + l_cd L_cd + l_lap L_lap (eq. (2)) and the points it sees."""

    model_config = _FROZEN

    w_arap: float = Field(1.0, ge=0, le=MAX_MAGNITUDE, description="lambda_arap, eq. (2).")
    w_chamfer: float = Field(0.1, ge=0, le=MAX_MAGNITUDE, description="lambda_cd, eq. (2).")
    w_laplacian: float = Field(0.01, ge=0, le=MAX_MAGNITUDE, description="lambda_lap, eq. (2).")
    laplacian_acts: bool = Field(
        True, description="Give the Laplacian term a gradient. False reproduces the released "
        "code, which evaluates it without gradient (it then changes only the reported loss)."
    )
    laplacian_k: int = Field(8, ge=1, le=MAX_MAGNITUDE, description="Neighbours of the Laplacian (first order).")
    correspondences: Literal["sampled", "kdtree"] = Field(
        "kdtree", description="'sampled': brute-force nearest neighbours between "
        "`chamfer_samples` random points of each cloud, redrawn every step (released; Adam "
        "only); 'kdtree': nearest neighbours of all optimisation points and observation samples "
        "from KD-trees, refreshed every outer iteration."
    )
    chamfer_samples: int = Field(3000, ge=1, le=MAX_COUNT, description="Points of each cloud in the Chamfer L_cd.")
    max_prior_points: int | None = Field(
        3000, ge=1, le=MAX_COUNT, description="Optimise on a random subsample of the prior of this size and "
        "warp all points once at the end (None: all points take part)."
    )


class OptimiserConfig(BaseModel):
    """The solver of eq. (2) over the node rotations omega_j and translations t_j."""

    model_config = _FROZEN

    method: Literal["adam", "lbfgs"] = Field(
        "lbfgs", description="'adam': one Adam step per iteration (released); 'lbfgs': "
        "`inner_iterations` L-BFGS steps per outer iteration on fixed KD-tree correspondences, "
        "with the hand-written gradient."
    )
    iterations: int = Field(10, ge=1, le=MAX_ITERATIONS, description="Adam steps, or outer L-BFGS iterations.")
    inner_iterations: int = Field(6, ge=1, le=MAX_ITERATIONS, description="'lbfgs': L-BFGS steps per outer iteration.")
    inner_evaluations: int | None = Field(
        7, ge=1, le=MAX_ITERATIONS, description="'lbfgs': at most this many loss evaluations per outer iteration "
        "(line-search trials included; None: no limit beyond `inner_iterations` steps)."
    )
    learning_rate: float = Field(0.001, gt=0, le=MAX_MAGNITUDE, description="'adam': learning rate (released 0.001).")
    lr_decay: float = Field(0.999, gt=0, le=1, description="'adam': exponential decay per step.")
    loss_tolerance: float = Field(
        1e-7, ge=0, le=MAX_MAGNITUDE, description="Stop when the loss falls below this (square metres at plant "
        "scale 1; times scale^2, as the loss is a sum of squared lengths)."
    )
    relative_tolerance: float = Field(
        1e-3, ge=0, le=MAX_MAGNITUDE, description="Stop when an outer iteration lowers the loss by less than this "
        "fraction (0 disables; the released code has no such test)."
    )
    coarse_iterations: int = Field(
        10, ge=0, le=MAX_ITERATIONS, description="'lbfgs': outer iterations on a coarser graph (nodes every "
        "`coarse_factor` x node_voxel) whose warp initialises the node transforms (0: start "
        "from the identity). The fine stage then runs `iterations` on the paper's graph."
    )
    coarse_factor: float = Field(
        3.0, gt=1, le=MAX_MAGNITUDE, description="Node spacing (and anchor kernel) of the coarse graph relative "
        "to the fine one."
    )


class ChecksConfig(BaseModel):
    """Input checks, divergence and the quality figures of the result."""

    model_config = _FROZEN

    min_observation_points: int = Field(
        30, ge=1, le=MAX_COUNT, description="An observation with fewer points raises ValueError."
    )
    no_overlap_margin: float = Field(
        0.05, ge=0, le=MAX_MAGNITUDE, description="If no observation point lies within this distance of the "
        "prior (before the warp), RegistrationError is raised, metres."
    )
    overlap_distance: float = Field(
        0.008, gt=0, le=MAX_MAGNITUDE, description="An observation point is explained when the warped prior is "
        "within this distance, metres."
    )
    min_overlap: float = Field(
        0.5, ge=0, le=1, description="Below this fraction of explained observation points the "
        "result is flagged low_confidence."
    )
    thickness_radius: float = Field(
        0.003, gt=0, le=MAX_MAGNITUDE, description="Confidence: the warped prior's points within this distance of an "
        "observed patch's centre, along its plane, measure the prior's thickness there, metres."
    )
    thickness_depth: float = Field(
        0.006, gt=0, le=MAX_MAGNITUDE, description="Confidence: ... and within this distance of the patch's plane on "
        "either side, metres."
    )
    thickness_tolerance: float = Field(
        0.001, gt=0, le=MAX_MAGNITUDE, description="Confidence: a prior this thick (RMS spread across the observed "
        "surface about its own middle layer, metres) halves the confidence."
    )
    min_confidence: float = Field(
        0.25, ge=0, le=1, description="Below this confidence the result is flagged low_confidence."
    )
    metric_points: int | None = Field(
        20000, ge=1, le=MAX_COUNT, description="chamfer_before/after and the overlap fraction are measured on "
        "at most this many random points of each cloud (None: all)."
    )
    divergence_factor: float = Field(
        10.0, gt=1, le=MAX_MAGNITUDE, description="Stop as diverged when the loss exceeds this multiple of the "
        "best loss so far."
    )
    converged_tolerance: float = Field(
        0.01, ge=0, le=1, description="A registration whose budget ran out is `converged` when its "
        "best loss improved by less than this fraction over the last outer L-BFGS iteration (Adam: "
        "over its last tenth of steps): the warp had stopped improving. Reported only; the "
        "optimisation and its result do not depend on it."
    )


class RegistrationConfig(BaseModel):
    """Settings of the embedded-deformation registration (paper Sec. III-A, docs/method.md#the-released-implementation).

    Every length (``graph.node_voxel``, ``graph.anchor_sigma``, ``checks.overlap_distance``,
    ``checks.no_overlap_margin``) is multiplied by ``scale`` (see :meth:`length`), the plant
    scale s: a plant ``s`` times larger than the 0.12 m reference has ``scale = s``.
    """

    model_config = _FROZEN

    name: str = Field("custom", description="Profile name reported in the result.")
    scale: float = Field(
        1.0, gt=0, le=MAX_MAGNITUDE, description="Plant scale s: the lengths of every stage are metres at s = 1 and "
        "are multiplied by it. The planner sets it from its plant_scale (tpvp.scale); set it here "
        "only when calling register() on its own."
    )
    graph: GraphConfig = Field(default_factory=GraphConfig, description="Deformation graph, eq. (1).")
    loss: LossConfig = Field(default_factory=LossConfig, description="Loss, eq. (2).")
    optimiser: OptimiserConfig = Field(default_factory=OptimiserConfig, description="Solver of eq. (2).")
    checks: ChecksConfig = Field(default_factory=ChecksConfig, description="Input checks and quality figures.")
    device: Literal["cpu", "cuda", "auto"] = Field(
        "cpu", description="Torch device; 'auto' takes CUDA when available."
    )
    threads: int | None = Field(
        1, ge=1, le=MAX_WORKERS, description="torch.set_num_threads for CPU runs (None leaves it alone)."
    )
    seed: int = Field(0, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, description="Seed of the point subsampling.")

    @model_validator(mode="after")
    def _lbfgs_needs_kdtree(self) -> "RegistrationConfig":
        if self.optimiser.method == "lbfgs" and self.loss.correspondences != "kdtree":
            raise ValueError("optimiser.method 'lbfgs' needs loss.correspondences 'kdtree' (its gradient is "
                             "written for fixed correspondences); use method 'adam' with 'sampled'")
        return self

    def length(self, value: float) -> float:
        """A configured length in metres after ``scale``."""
        return value * self.scale


_PRESETS = Presets(__package__, default="default")

#: The profile names :func:`get_profile` knows: ``default`` (the field defaults) and one per YAML
#: file in ``tpvp/registration/presets/`` (``released``: the authors' released code).
PROFILES: tuple[str, ...] = _PRESETS.names


def get_profile(name: str) -> RegistrationConfig:
    """The named registration profile (one of :data:`PROFILES`): the field defaults with the
    profile's settings, named ``name``."""
    return _profile(_PRESETS.check(name))


@cache
def _profile(name: str) -> RegistrationConfig:
    return RegistrationConfig.model_validate({**_PRESETS.settings(name), "name": name})
