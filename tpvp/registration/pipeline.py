"""``register``: the embedded-deformation registration of one prior onto one observation."""

from __future__ import annotations

import time

import numpy as np
import torch

from tpvp.data.readers import validate_points
from tpvp.errors import RegistrationError
from tpvp.neighbours import Neighbours, symmetric_chamfer

from .config import ChecksConfig, RegistrationConfig, get_profile
from .graph import apply_warp, build_graph
from .loss import EDLoss
from .result import RegistrationResult
from .so3 import so3_exp
from .solver import solve

__all__ = ["register"]


def register(prior: np.ndarray, observation: np.ndarray, *,
             config: RegistrationConfig | None = None) -> RegistrationResult:
    """Bend ``prior (N, 3)`` onto ``observation (M, 3)`` (same world frame, metres).

    ``config``: default the ``default`` profile. Raises ``ValueError`` for malformed clouds or
    an observation with fewer than ``config.checks.min_observation_points`` points,
    :class:`RegistrationError` when the two clouds do not overlap at all or the loss becomes
    NaN. A diverging loss stops the optimisation and returns the best warp seen with
    ``converged=False, low_confidence=True``.
    """
    config = get_profile("default") if config is None else config
    prior = validate_points(prior, "prior", min_points=1)
    observation = validate_points(observation, "observation", min_points=config.checks.min_observation_points)
    start = time.perf_counter()
    device = _device(config.device)
    if device.type == "cpu" and config.threads is not None and torch.get_num_threads() != config.threads:
        torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)

    # 1. the graph on the whole prior, anchors for the points that take part in the optimisation
    points = _subsample(prior, config.loss.max_prior_points, rng)
    graph = build_graph(prior, points, config)
    _check_overlap(graph.nodes, observation,
                   config.length(config.checks.no_overlap_margin + config.graph.node_voxel))

    # 2. optimise the node transforms on eq. (2)
    problem = EDLoss(points, observation, graph, config, device, rng)
    solution = solve(problem, points, graph)

    # 3. warp every prior point once with the best node transforms (float64)
    warped = apply_warp(
        prior, graph.nodes, so3_exp(solution.omega.double()).cpu().numpy(),
        (solution.tau.double() * problem.t_unit).cpu().numpy(),
        anchors=config.graph.anchors, sigma=config.length(config.graph.anchor_sigma),
    )

    # 4. quality figures on at most `metric_points` points of each cloud
    before, after, explained = _quality(prior, warped, observation, config)
    checks = config.checks
    message = solution.message
    low = explained < checks.min_overlap or "diverged" in message
    if explained < checks.min_overlap:
        message += f"; only {explained:.0%} of the observation lies near the warped prior"
    return RegistrationResult(
        warped=warped, chamfer_before=before, chamfer_after=after, iterations=solution.iterations,
        seconds=time.perf_counter() - start, converged=solution.converged, low_confidence=bool(low),
        message=message, profile=config.name,
    )


def _quality(prior: np.ndarray, warped: np.ndarray, observation: np.ndarray,
             config: RegistrationConfig) -> tuple[float, float, float]:
    """Chamfer before and after (metres) and the fraction of the observation within
    ``overlap_distance`` of the warped prior, on at most ``metric_points`` points of each."""
    checks: ChecksConfig = config.checks
    metric_rng = np.random.default_rng(config.seed + 1)
    keep = _subsample(np.arange(len(prior)), checks.metric_points, metric_rng)
    obs_m = _subsample(observation, checks.metric_points, metric_rng)
    obs_tree = Neighbours(obs_m)
    before = symmetric_chamfer(prior[keep], obs_m, tree_b=obs_tree)
    after_tree = Neighbours(warped[keep])
    after = symmetric_chamfer(warped[keep], obs_m, tree_a=after_tree, tree_b=obs_tree)
    near = after_tree.query(obs_m)[0] < config.length(checks.overlap_distance)
    return before, after, float(near.mean())


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("config.device is 'cuda' but torch reports no CUDA device")
    return torch.device(name)


def _check_overlap(nodes: np.ndarray, observation: np.ndarray, margin: float) -> None:
    """RegistrationError when no observation point is within ``margin`` of a graph node."""
    nearest = Neighbours(nodes).query(observation, distance_upper_bound=margin)[0]
    if not np.isfinite(nearest).any():
        raise RegistrationError(
            f"prior and observation do not overlap: no observation point within {margin:.3g} m "
            "of the prior (are they in the same frame?)"
        )


def _subsample(points: np.ndarray, size: int | None, rng: np.random.Generator) -> np.ndarray:
    if size is None or len(points) <= size:
        return points
    return points[np.sort(rng.choice(len(points), size, replace=False))]
