"""Drivers that minimise eq. (2) over the node transforms: Adam (released) and outer L-BFGS
iterations on refreshed KD-tree correspondences, with the coarse-graph start of the latter."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from tpvp.errors import RegistrationError

from .config import RegistrationConfig
from .graph import DeformationGraph, blend_warp, graph_on_nodes, voxel_nodes
from .lbfgs import CurvaturePair, lbfgs
from .loss import EDLoss
from .so3 import so3_exp

__all__ = ["Solution", "run_adam", "run_lbfgs", "coarse_start", "solve"]


class Solution(NamedTuple):
    """The best node transforms a driver found and how it stopped."""

    omega: torch.Tensor
    """``(J, 3)`` axis-angle node rotations."""
    tau: torch.Tensor
    """``(J, 3)`` node translations in units of the loss's ``t_unit`` metres."""
    iterations: int
    converged: bool
    """True when a stopping test ended the optimisation, or when its budget ended with the best
    loss no longer improving (:func:`budget_end`); False when it diverged or was still improving."""
    message: str


class _Best(NamedTuple):
    value: float
    omega: torch.Tensor
    tau: torch.Tensor


def nan_error(iteration: int) -> RegistrationError:
    return RegistrationError(f"the registration loss became NaN or Inf at iteration {iteration}")


def budget_end(best_before: float, best: float, tolerance: float, what: str) -> tuple[bool, str]:
    """``(converged, message)`` of an optimisation whose iteration budget ran out: converged when
    the best loss ``best`` is less than ``tolerance`` (a fraction) below ``best_before``, the best
    before ``what`` (the last outer iteration, or the last tenth of the Adam steps)."""
    gain = (best_before - best) / best_before if math.isfinite(best_before) and best_before > 0 else math.inf
    if gain < tolerance:
        return True, f"iteration budget used; converged: {what} improved the loss by {gain:.2%} (< {tolerance:.0%})"
    shown = "" if not math.isfinite(gain) else f" by {gain:.2%}"
    return False, f"iteration budget used while still improving: {what} improved the loss{shown} (>= {tolerance:.0%})"


def solve(problem: EDLoss, points: np.ndarray, graph: DeformationGraph) -> Solution:
    """Minimise ``problem`` with its config's method from the identity (Adam) or from a coarse
    graph's warp (L-BFGS with ``coarse_iterations > 0``); ``points`` are its optimisation points."""
    optimiser = problem.config.optimiser
    if optimiser.method == "adam":
        zeros = torch.zeros((len(graph.nodes), 3), dtype=torch.float32, device=problem.device)
        return run_adam(problem, zeros, zeros.clone())
    if optimiser.coarse_iterations > 0:
        omega, tau, coarse_iterations = coarse_start(points, graph, problem)
    else:
        omega = torch.zeros((len(graph.nodes), 3), dtype=torch.float32, device=problem.device)
        tau, coarse_iterations = torch.zeros_like(omega), 0
    fine = run_lbfgs(problem, omega, tau)
    return fine._replace(iterations=fine.iterations + coarse_iterations)


def run_adam(problem: EDLoss, omega: torch.Tensor, tau: torch.Tensor) -> Solution:
    """One Adam step per iteration with exponential learning-rate decay (the released solver)."""
    config = problem.config
    optimiser, checks = config.optimiser, config.checks
    omega, tau = omega.requires_grad_(True), tau.requires_grad_(True)
    opt = torch.optim.Adam([omega, tau], lr=optimiser.learning_rate)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=optimiser.lr_decay)
    best = _Best(math.inf, omega.detach().clone(), tau.detach().clone())
    window = max(1, optimiser.iterations // 10)  # the last tenth of the steps decides `converged`
    best_before_window = math.inf
    for it in range(1, optimiser.iterations + 1):
        if config.loss.correspondences == "kdtree":
            problem.refresh(omega, tau)
        opt.zero_grad()
        loss = problem.value(omega, tau)
        value = float(loss.detach())
        if not math.isfinite(value):
            raise nan_error(it)
        if it == optimiser.iterations - window + 1:
            best_before_window = best.value
        if value < best.value:
            best = _Best(value, omega.detach().clone(), tau.detach().clone())
        elif value > checks.divergence_factor * best.value:
            return Solution(best.omega, best.tau, it, False, f"diverged at iteration {it} (loss rising)")
        if value < optimiser.loss_tolerance * config.scale**2:
            return Solution(best.omega, best.tau, it, True, f"loss below {optimiser.loss_tolerance:g}")
        loss.backward()
        opt.step()
        sched.step()
    converged, message = budget_end(best_before_window, best.value, checks.converged_tolerance,
                                    f"the last {window} steps")
    return Solution(best.omega, best.tau, optimiser.iterations, converged, message)


def run_lbfgs(problem: EDLoss, omega: torch.Tensor, tau: torch.Tensor) -> Solution:
    """Outer iterations of (refresh correspondences, ``inner_iterations`` L-BFGS steps).

    The node transforms are one flat vector ``[omega (J x 3), tau (J x 3)]``; the loss is
    scaled by ``problem.loss_unit`` (translations in node-voxel units balance radians). Each
    refresh starts a fresh curvature history (the correspondences changed). Returns the lowest
    loss seen at refreshed correspondences.
    """
    config = problem.config
    optimiser = config.optimiser
    n_nodes = omega.shape[0]
    x = torch.cat([omega.detach().reshape(-1), tau.detach().reshape(-1)])

    def split(flat):
        return flat[: 3 * n_nodes].view(n_nodes, 3).clone(), flat[3 * n_nodes :].view(n_nodes, 3).clone()

    def fun(flat):
        with torch.no_grad():
            loss, g_o, g_t = problem.value_and_grad(flat[: 3 * n_nodes].view(n_nodes, 3),
                                                    flat[3 * n_nodes :].view(n_nodes, 3))
        grad = torch.cat([g_o.reshape(-1), g_t.reshape(-1)])
        return float(loss) / problem.loss_unit, grad / problem.loss_unit

    def stop(x_best, it, converged, message):
        return Solution(*split(x_best), it, converged, message)

    previous = math.inf
    best_value, best_x = math.inf, x.clone()
    for it in range(1, optimiser.iterations + 1):
        problem.refresh(*split(x))
        value, grad = fun(x)
        if not math.isfinite(value):
            raise nan_error(it)
        if value < best_value:
            best_value, best_x = value, x.clone()
        elif value > config.checks.divergence_factor * best_value:
            return stop(best_x, it, False, f"diverged at iteration {it} (loss rising)")
        if value * problem.loss_unit < optimiser.loss_tolerance * config.scale**2:
            return stop(best_x, it, True, f"loss below {optimiser.loss_tolerance:g}")
        if abs(previous - value) < optimiser.relative_tolerance * previous:
            return stop(best_x, it, True, f"loss change below {optimiser.relative_tolerance:g}")
        previous = value
        memory: list[CurvaturePair] = []
        x = lbfgs(fun, x, value, grad, optimiser.inner_iterations, memory, budget=optimiser.inner_evaluations)
        if not torch.isfinite(x).all():
            raise nan_error(it)
    # score the last step's parameters at fresh correspondences
    problem.refresh(*split(x))
    value, _ = fun(x)
    best_before = best_value
    if math.isfinite(value) and value < best_value:
        best_value, best_x = value, x.clone()
    converged, message = budget_end(best_before, best_value, config.checks.converged_tolerance,
                                    "the last outer iteration")
    return stop(best_x, optimiser.iterations, converged, message)


def coarse_start(points: np.ndarray, graph: DeformationGraph,
                 problem: EDLoss) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Initial fine-graph transforms from a registration on a coarser graph.

    The coarse graph's nodes are the fine nodes voxel-down-sampled at ``coarse_factor x
    node_voxel`` (its anchor kernel widened by the same factor); ``coarse_iterations`` outer
    L-BFGS iterations on the same points and observation (``problem.on_graph``) fit it. Each
    fine node then takes the coarse warp's translation of its own position and the rotation
    nearest (SVD projection) to the coarse warp's blended linear part there, so the fine warp
    starts as the coarse one and the fine optimisation minimises the unchanged eq. (2).
    ``points``: the optimisation points (numpy). Returns ``(omega (J, 3), tau (J, 3) in the
    fine problem's units, iterations used)``.
    """
    config = problem.config
    coarse_config = _coarse_config(config)
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=problem.device)  # noqa: E731
    coarse_graph = coarse_config.graph
    coarse_nodes = voxel_nodes(graph.nodes, coarse_config.length(coarse_graph.node_voxel))
    if len(coarse_nodes) < 2:
        zeros = as_t(np.zeros((len(graph.nodes), 3)))
        return zeros, zeros.clone(), 0
    sigma = coarse_config.length(coarse_graph.anchor_sigma)
    coarse = problem.on_graph(graph_on_nodes(coarse_nodes, points, graph_k=coarse_graph.graph_k,
                                             anchors=coarse_graph.anchors, sigma=sigma), coarse_config)
    zeros = as_t(np.zeros((len(coarse_nodes), 3)))
    fit = run_lbfgs(coarse, zeros, zeros.clone())
    # the coarse warp at the fine nodes: blended linear part and moved position
    linear, moved = blend_warp(
        graph.nodes, coarse_nodes, so3_exp(fit.omega.double()).cpu().numpy(),
        (fit.tau.double() * coarse.t_unit).cpu().numpy(), anchors=coarse_graph.anchors, sigma=sigma,
    )
    omega = Rotation.from_matrix(linear).as_rotvec()  # nearest rotation of each blend
    return as_t(omega), as_t((moved - graph.nodes) / problem.t_unit), fit.iterations


def _coarse_config(config: RegistrationConfig) -> RegistrationConfig:
    """``config`` with the graph spacing and kernel ``coarse_factor`` times wider and the coarse
    stage's iteration budget."""
    factor = config.optimiser.coarse_factor
    graph = config.graph
    return config.model_copy(update={
        "graph": graph.model_copy(update={"node_voxel": graph.node_voxel * factor,
                                          "anchor_sigma": graph.anchor_sigma * factor}),
        "optimiser": config.optimiser.model_copy(update={"iterations": config.optimiser.coarse_iterations}),
    })
