"""Non-rigid registration of the previous cycle's model onto this cycle's partial scan.

Embedded deformation (ED, Sumner et al. 2007) as in the paper's Sec. III-A: graph nodes
``n_j`` come from voxel down-sampling the prior ``P``; each prior point ``p_i`` is attached to
its ``K_a`` nearest nodes with normalised Gaussian weights ``w_ij``; every node carries a
rotation ``R_j = exp([omega_j]_x)`` (axis-angle, exponential map) and a translation ``t_j``;
the warp is

    p~_i = sum_j w_ij (R_j (p_i - n_j) + n_j + t_j)                                    (1)

and the loss ``L = l_arap L_arap + l_cd L_cd + l_lap L_lap`` (2) with weights 1.0 / 0.1 / 0.01.

Two named profiles (:data:`PROFILES`):

* ``released`` reproduces the authors' released code (docs/method.md#the-released-implementation): Adam, learning
  rate 0.001 with 0.999 decay, 300 steps, early stop below 1e-7, ``K_a = 4``, 8-NN node graph
  with 1/d weights, anchor sigma 1.5 x 0.004 m, Chamfer on 1000 random points of each cloud per
  step, and a Laplacian term that is evaluated without gradient (so it never acts).
* ``default`` is the same model solved quickly: the prior is represented by a fixed
  subsample during the optimisation (the warp is applied to all points once at the end),
  Chamfer correspondences come from KD-trees refreshed every outer step, each outer step runs
  a few L-BFGS iterations (the project's own, :func:`_lbfgs`) on a hand-written gradient
  (:meth:`_Problem.loss_and_grad`), and a first stage on a coarser graph supplies the starting
  transforms (:func:`_coarse_start`). Its Laplacian term acts (with gradient). See
  ``docs/registration.md`` for the measurements behind the choice.
* ``gauss_newton`` solves the same least-squares energy by Levenberg-Marquardt with an analytic
  sparse Jacobian (numpy / scipy.sparse, CPU only): one damped Gauss-Newton step per KD-tree
  refresh. Measured less accurate and slower than ``default`` (registration benchmark, 36
  cases: 1.116 against 0.902 mm, p50 0.91 against 0.43 s), so it is an option, not the default.

All lengths are metres for a plant of 0.12 m radius (plant scale 1) and are multiplied by
``RegistrationConfig.scale``, which the planner sets from its ``plant_scale`` (:mod:`tpvp.scale`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from scipy import sparse
from scipy.spatial.transform import Rotation

from tpvp.data.readers import validate_points
from tpvp.errors import RegistrationError
from tpvp.neighbours import Neighbours, symmetric_chamfer

__all__ = [
    "RegistrationConfig",
    "RegistrationResult",
    "PROFILES",
    "get_profile",
    "register",
    "rigid_icp",
    "ALIGNMENTS",
    "alignment_scores",
    "choose_alignment",
    "select_alignment",
    "so3_exp",
    "DeformationGraph",
    "build_graph",
]


class RegistrationConfig(BaseModel):
    """Settings of the embedded-deformation registration (paper Sec. III-A, docs/method.md#the-released-implementation).

    Every length is multiplied by ``scale`` (see :meth:`length`), the plant scale s: a plant
    ``s`` times larger than the 0.12 m reference has ``scale = s``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field("custom", description="Profile name reported in the result.")
    scale: float = Field(
        1.0, gt=0, description="Plant scale s: node_voxel, anchor_sigma, chamfer_trim, "
        "overlap_distance and no_overlap_margin are metres at s = 1 and are multiplied by it. "
        "The planner sets it from its plant_scale (tpvp.scale); set it here only when calling "
        "register() on its own."
    )
    node_voxel: float = Field(
        0.004, gt=0, description="Voxel size of the node down-sampling, metres (Sec. III-A)."
    )
    graph_k: int = Field(8, ge=1, description="k of the k-NN node graph (edges, ARAP term).")
    anchors: int = Field(4, ge=1, description="K_a, nodes each point is attached to.")
    anchor_sigma: float = Field(
        0.006, gt=0, description="Gaussian anchor kernel exp(-d^2/sigma^2), metres (1.5 x 0.004)."
    )
    w_arap: float = Field(1.0, ge=0, description="lambda_arap, eq. (2).")
    w_chamfer: float = Field(0.1, ge=0, description="lambda_cd, eq. (2).")
    w_laplacian: float = Field(0.01, ge=0, description="lambda_lap, eq. (2).")
    laplacian_acts: bool = Field(
        True, description="Give the Laplacian term a gradient. False reproduces the released "
        "code, which evaluates it without gradient (it then changes only the reported loss)."
    )
    laplacian_k: int = Field(8, ge=1, description="Neighbours of the Laplacian (first order).")
    optimizer: Literal["adam", "lbfgs", "gauss_newton"] = Field(
        "lbfgs", description="'adam': one Adam step per iteration (released); 'lbfgs': "
        "`inner_iterations` L-BFGS steps per outer iteration on fixed correspondences; "
        "'gauss_newton': one Levenberg-Marquardt step per outer iteration on the least-squares "
        "form of eq. (2) with an analytic sparse Jacobian (numpy/scipy, CPU; 'kdtree' "
        "correspondences only)."
    )
    lm_damping: float = Field(
        1e-4, gt=0, description="'gauss_newton': initial Levenberg-Marquardt damping, a multiple "
        "of diag(J^T W J); divided by 3 after an accepted step, multiplied by 4 after a rejected one."
    )
    laplacian_hessian: Literal["full", "diagonal"] = Field(
        "diagonal", description="'gauss_newton': the Laplacian's Gauss-Newton block in the normal "
        "equations, exact ('full') or its diagonal ('diagonal', a much sparser system; the gradient "
        "and the step acceptance always use the exact energy)."
    )
    linear_solver: Literal["splu", "cg"] = Field(
        "splu", description="'gauss_newton': sparse LU of the damped normal equations, or "
        "conjugate gradients with a Jacobi preconditioner."
    )
    gradient: Literal["analytic", "autograd"] = Field(
        "analytic", description="'lbfgs' with 'kdtree' correspondences: the loss gradient "
        "written out by hand (one forward and one reverse pass, no autograd graph) or "
        "torch autograd; the same numbers to float32 rounding, the first several times faster."
    )
    inner_evaluations: int | None = Field(
        None, ge=1, description="'lbfgs': at most this many loss evaluations per outer iteration "
        "(line-search trials included; None: no limit beyond `inner_iterations` steps)."
    )
    coarse_iterations: int = Field(
        0, ge=0, description="'lbfgs': outer iterations on a coarser graph (nodes every "
        "`coarse_factor` x node_voxel) whose warp initialises the node transforms (0: start "
        "from the identity). The fine stage then runs `iterations` on the paper's graph."
    )
    coarse_factor: float = Field(
        3.0, gt=1, description="Node spacing (and anchor kernel) of the coarse graph relative "
        "to the fine one."
    )
    reset_history: bool = Field(True, description="'lbfgs': clear the curvature history at each refresh.")
    iterations: int = Field(300, ge=1, description="Adam steps, or outer L-BFGS iterations.")
    inner_iterations: int = Field(5, ge=1, description="L-BFGS steps per outer iteration.")
    learning_rate: float = Field(0.001, gt=0, description="Adam learning rate (released 0.001).")
    lr_decay: float = Field(0.999, gt=0, le=1, description="Exponential decay per Adam step.")
    loss_tolerance: float = Field(
        1e-7, ge=0, description="Stop when the loss falls below this (square metres at plant "
        "scale 1; times scale^2, as the loss is a sum of squared lengths)."
    )
    relative_tolerance: float = Field(
        0.0, ge=0, description="Stop when an outer iteration lowers the loss by less than this "
        "fraction (0 disables; the released code has no such test)."
    )
    correspondences: Literal["sampled", "kdtree"] = Field(
        "sampled", description="'sampled': brute-force nearest neighbours between "
        "`chamfer_samples` random points of each cloud, redrawn every step (released); "
        "'kdtree': nearest neighbours of all optimisation points and observation samples "
        "from KD-trees, refreshed every outer iteration."
    )
    chamfer_trim: float | None = Field(
        None, ge=0, description="'kdtree' mode only: prior-to-observation pairs longer than this "
        "(metres, before scale) are left out of the Chamfer, since a partial scan cannot explain "
        "the prior's unseen side (None: the paper's untrimmed symmetric Chamfer)."
    )
    chamfer_samples: int = Field(1000, ge=1, description="Points of each cloud in the Chamfer.")
    max_prior_points: int | None = Field(
        None, ge=1, description="Optimise on a random subsample of the prior of this size and "
        "warp all points once at the end (None: all points take part)."
    )
    min_observation_points: int = Field(
        30, ge=1, description="An observation with fewer points raises ValueError."
    )
    overlap_distance: float = Field(
        0.008, gt=0, description="An observation point is explained when the warped prior is "
        "within this distance, metres."
    )
    min_overlap: float = Field(
        0.5, ge=0, le=1, description="Below this fraction of explained observation points the "
        "result is flagged low_confidence."
    )
    no_overlap_margin: float = Field(
        0.05, ge=0, description="If no observation point lies within this distance of the "
        "prior (before the warp), RegistrationError is raised, metres."
    )
    metric_points: int | None = Field(
        20000, ge=1, description="chamfer_before/after and the overlap fraction are measured on "
        "at most this many random points of each cloud (None: all)."
    )
    divergence_factor: float = Field(
        10.0, gt=1, description="Stop as diverged when the loss exceeds this multiple of the "
        "best loss so far."
    )
    device: Literal["cpu", "cuda", "auto"] = Field(
        "cpu", description="Torch device; 'auto' takes CUDA when available."
    )
    threads: int | None = Field(
        1, ge=1, description="torch.set_num_threads for CPU runs (None leaves it alone); one "
        "thread measured fastest for these small problems on a shared 2-core machine."
    )
    seed: int = Field(0, description="Seed of the point subsampling.")

    def length(self, value: float) -> float:
        """A configured length in metres after ``scale``."""
        return value * self.scale


PROFILES: dict[str, RegistrationConfig] = {
    "released": RegistrationConfig(
        name="released",
        optimizer="adam",
        iterations=300,
        learning_rate=0.001,
        lr_decay=0.999,
        loss_tolerance=1e-7,
        correspondences="sampled",
        chamfer_samples=1000,
        laplacian_acts=False,
        max_prior_points=None,
    ),
    "default": RegistrationConfig(
        name="default",
        optimizer="lbfgs",
        coarse_iterations=10,
        coarse_factor=3.0,
        iterations=10,
        inner_iterations=6,
        inner_evaluations=7,
        correspondences="kdtree",
        chamfer_samples=3000,
        max_prior_points=3000,
        laplacian_acts=True,
        relative_tolerance=1e-3,
    ),
    "gauss_newton": RegistrationConfig(
        name="gauss_newton",
        optimizer="gauss_newton",
        iterations=20,
        lm_damping=0.01,
        linear_solver="cg",
        laplacian_hessian="diagonal",
        correspondences="kdtree",
        chamfer_samples=3000,
        max_prior_points=3000,
        laplacian_acts=True,
        relative_tolerance=1e-3,
    ),
}


def get_profile(name: str) -> RegistrationConfig:
    """The named registration profile ("default", "released" or "gauss_newton")."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"name must be one of {sorted(PROFILES)}, got {name!r}") from None


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of one registration.

    ``warped`` is the prior after the warp, ``(N, 3)`` float64 metres, in the input order.
    ``chamfer_before`` / ``chamfer_after``: symmetric Chamfer distance (mean of the two mean
    nearest-neighbour distances) between the (warped) prior and the observation, metres.
    ``converged`` is False when the iteration budget ran out without meeting a stopping test or
    the optimisation diverged; ``low_confidence`` flags a warp that explains too little of the
    observation (``message`` says why).
    """

    warped: np.ndarray
    chamfer_before: float
    chamfer_after: float
    iterations: int
    seconds: float
    converged: bool
    low_confidence: bool
    message: str
    profile: str
    alignment: str = "warp"
    """Which candidate ``warped`` is: ``"warp"`` (the registration's own result), ``"rigid"``
    (the rigid ICP alignment) or ``"none"`` (the prior unchanged); see :func:`choose_alignment`."""
    alignment_scores: dict[str, float] | None = None
    """The ground-truth-free score of each candidate :func:`choose_alignment` compared, metres."""


# ---------------------------------------------------------------------------------------------
# Rotations


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, batched: axis-angle ``(..., 3)`` -> rotation matrices ``(..., 3, 3)``.

    ``R = I + A [w]_x + B [w]_x^2`` with ``A = sin(t)/t``, ``B = (1 - cos t)/t^2``,
    ``t = |w|``; below ``t = 1e-3`` the Taylor series are used, so values and gradients are
    finite at zero.
    """
    theta2 = (omega * omega).sum(-1)
    small = theta2 < 1e-6
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    safe = safe2.sqrt()
    a = torch.where(small, 1 - theta2 / 6 + theta2 * theta2 / 120, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2 * theta2 / 720, (1 - torch.cos(safe)) / safe2)
    k = _skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(k)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_left_jacobian(omega: torch.Tensor) -> torch.Tensor:
    """Left Jacobian of SO(3), batched: ``(..., 3)`` -> ``(..., 3, 3)``.

    ``exp(omega + d) = exp([J_l d]_x) exp(omega)`` to first order in ``d``;
    ``J_l = I + B [w]_x + C [w]_x^2`` with ``B = (1 - cos t)/t^2``, ``C = (t - sin t)/t^3``
    (Taylor series below ``t = 1e-3``).
    """
    return _so3_exp_and_left_jacobian(omega)[1]


def _so3_exp_and_left_jacobian(omega: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`so3_exp` and :func:`so3_left_jacobian` of ``omega (..., 3)`` sharing their terms.

    With ``[w]_x^2 = w w^T - t^2 I``: ``R = (1 - B t^2) I + A [w]_x + B w w^T`` and
    ``J_l = (1 - C t^2) I + B [w]_x + C w w^T``, assembled as rows of 9 (no 3 x 3 products).
    """
    theta2 = (omega * omega).sum(-1, keepdim=True)
    small = theta2 < 1e-6
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    safe = safe2.sqrt()
    sin, cos = torch.sin(safe), torch.cos(safe)
    t4 = theta2 * theta2
    a = torch.where(small, 1 - theta2 / 6 + t4 / 120, sin / safe)
    b = torch.where(small, 0.5 - theta2 / 24 + t4 / 720, (1 - cos) / safe2)
    c = torch.where(small, 1 / 6 - theta2 / 120 + t4 / 5040, (safe - sin) / (safe2 * safe))
    batch = omega.shape[:-1]
    skew = _skew(omega).reshape(*batch, 9)
    outer = (omega[..., :, None] * omega[..., None, :]).reshape(*batch, 9)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).reshape(9)
    rotation = eye * (1 - b * theta2) + a * skew + b * outer
    left = eye * (1 - c * theta2) + b * skew + c * outer
    return rotation.view(*batch, 3, 3), left.view(*batch, 3, 3)


def _skew(omega: torch.Tensor) -> torch.Tensor:
    """``[w]_x`` for ``omega (..., 3)``, shape ``(..., 3, 3)``."""
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*omega.shape[:-1], 3, 3)


# ---------------------------------------------------------------------------------------------
# Deformation graph


@dataclass(frozen=True)
class DeformationGraph:
    """Nodes, node graph and point anchors of an ED model (numpy, float64 metres).

    ``nodes (J, 3)``; ``edges (J, k)`` int64 neighbour indices with ``edge_weights (J, k)``
    (1/d, rows summing to one); ``anchor_index (P, K_a)`` / ``anchor_weight (P, K_a)`` for the
    points the graph was built for.
    """

    nodes: np.ndarray
    edges: np.ndarray
    edge_weights: np.ndarray
    anchor_index: np.ndarray
    anchor_weight: np.ndarray


def voxel_nodes(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroids of the points in each occupied ``voxel`` cube, ``(J, 3)``, sorted by voxel.

    The centroid (as open3d's ``voxel_down_sample``) rather than the cube centre keeps each
    node on the surface it stands for.
    """
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=points[:, c], minlength=counts.size) for c in range(3)], 1)
    return sums / counts[:, None]


def anchor_weights(points: np.ndarray, nodes: np.ndarray, k: int, sigma: float, tree: Neighbours | None = None):
    """The ``k`` nearest nodes of each point and their normalised Gaussian weights.

    Returns ``(index (P, k) int64, weight (P, k) float64)``; rows of ``weight`` sum to one.
    ``tree``: a :class:`Neighbours` over ``nodes`` when already built.
    """
    k = min(k, len(nodes))
    tree = Neighbours(nodes) if tree is None else tree
    dist, index = tree.query(points, k=k)
    dist = dist.reshape(len(points), k)
    index = index.reshape(len(points), k)
    # subtracting the nearest distance keeps exp() away from underflow; it cancels on normalising
    logits = -(dist**2 - dist[:, :1] ** 2) / sigma**2
    weight = np.exp(logits)
    weight /= weight.sum(axis=1, keepdims=True)
    return index.astype(np.int64), weight


def build_graph(prior: np.ndarray, points: np.ndarray, config: RegistrationConfig) -> DeformationGraph:
    """ED graph of ``prior (N, 3)`` with anchors for ``points (P, 3)`` (a subset of it)."""
    return graph_on_nodes(voxel_nodes(prior, config.length(config.node_voxel)), points, config)


def graph_on_nodes(nodes: np.ndarray, points: np.ndarray, config: RegistrationConfig) -> DeformationGraph:
    """The ED graph on given ``nodes (J, 3)``: k-NN edges with 1/d weights, anchors for ``points``."""
    tree = Neighbours(nodes)
    k = min(config.graph_k, len(nodes) - 1)
    if k >= 1:
        dist, edges = tree.query(nodes, k=k + 1)
        dist, edges = dist[:, 1:].reshape(len(nodes), k), edges[:, 1:].reshape(len(nodes), k)
        inv = 1.0 / np.maximum(dist, 1e-12)
        edge_weights = inv / inv.sum(axis=1, keepdims=True)
    else:  # a single node has no edges
        edges = np.zeros((len(nodes), 0), dtype=np.int64)
        edge_weights = np.zeros((len(nodes), 0))
    index, weight = anchor_weights(points, nodes, config.anchors, config.length(config.anchor_sigma), tree)
    return DeformationGraph(nodes, edges.astype(np.int64), edge_weights, index, weight)


def _warp(points, nodes, index, weight, rotations, translations):
    """Eq. (1) for ``points (P, 3)`` with anchors ``index/weight (P, K)``; torch tensors.

    Written as ``p~ = (sum_k w_k R_k) p + sum_k w_k c_k`` with ``c_k = n_k + t_k - R_k n_k``,
    so one gather of a ``(J, 12)`` table serves the whole warp (one cheap backward).
    """
    offsets = nodes + translations - (rotations * nodes[:, None, :]).sum(-1)
    table = torch.cat([rotations.reshape(-1, 9), offsets], 1)
    gathered = table.index_select(0, index.reshape(-1)).view(*index.shape, 12)
    blend = (weight[..., None] * gathered).sum(1)
    linear = blend[:, :9].view(-1, 3, 3)
    return (linear * points[:, None, :]).sum(-1) + blend[:, 9:]


def apply_warp(
    points: np.ndarray,
    nodes: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    *,
    anchors: int,
    sigma: float,
) -> np.ndarray:
    """Warp ``points (N, 3)`` by eq. (1) with node ``rotations (J, 3, 3)``, ``translations (J, 3)``.

    float64 numpy, metres. Eq. (1) is rewritten as ``p~ = (sum_j w_ij R_j) p + sum_j w_ij c_j``
    with ``c_j = n_j + t_j - R_j n_j``, and both blends are one sparse product with the
    ``(N, J)`` anchor-weight matrix, which avoids gathering ``(N, K_a, 3, 3)`` arrays.
    """
    return _blend_warp(points, nodes, rotations, translations, anchors, sigma)[1]


def _blend_warp(points, nodes, rotations, translations, anchors, sigma):
    """Eq. (1) at ``points``: ``(linear (N, 3, 3) = sum_j w_ij R_j, warped points (N, 3))``."""
    index, weight = anchor_weights(points, nodes, anchors, sigma)
    blend = _anchor_matrix(index, weight, len(nodes))
    offsets = nodes + translations - np.einsum("jab,jb->ja", rotations, nodes)
    per_point = blend @ np.concatenate([rotations.reshape(-1, 9), offsets], axis=1)
    linear = per_point[:, :9].reshape(-1, 3, 3)
    return linear, np.einsum("pab,pb->pa", linear, points) + per_point[:, 9:]


def _anchor_matrix(index: np.ndarray, weight: np.ndarray, n_nodes: int) -> sparse.csr_matrix:
    """The ``(P, J)`` CSR matrix of anchor weights: row ``i`` holds ``weight[i]`` at ``index[i]``."""
    k = index.shape[1]
    return sparse.csr_matrix(
        (np.asarray(weight, dtype=np.float64).ravel(), index.ravel(), np.arange(0, k * len(index) + 1, k)),
        shape=(len(index), n_nodes),
    )


def _umbrella_laplacian(neighbours: np.ndarray) -> sparse.csr_matrix:
    """``L = I - mean over neighbours`` as a ``(P, P)`` CSR matrix; ``neighbours (P, k)``."""
    n, k = neighbours.shape
    mean = sparse.csr_matrix(
        (np.full(neighbours.size, 1.0 / k), neighbours.ravel(), np.arange(0, neighbours.size + 1, k)), shape=(n, n))
    return (sparse.identity(n, format="csr") - mean).tocsr()


# ---------------------------------------------------------------------------------------------
# Gauss-Newton / Levenberg-Marquardt on the ED energy (numpy + scipy.sparse)


def _skew_rows(q: np.ndarray) -> np.ndarray:
    """``-[q]_x`` for ``q (..., 3)``, shape ``(..., 3, 3)``: ``d(w x q)/dw`` since ``w x q = -[q]_x w``."""
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    zero = np.zeros_like(x)
    return np.stack([zero, z, -y, -z, zero, x, y, -x, zero], -1).reshape(*q.shape, 3)


class _LeastSquares:
    """Eq. (2) as a weighted least-squares problem in the node transforms (float64 numpy).

    Unknowns per node ``j``: a rotation increment ``dw_j`` (composed on the left,
    ``R_j <- exp([dw_j]_x) R_j``) and a translation increment ``dt_j`` (metres); column
    ``6 j + c`` holds ``(dw_j, dt_j)[c]``. Residuals and their weights, so that the sum of
    weighted squares is the loss of :class:`_Problem` (kdtree mode):

    * Chamfer, prior sample -> observation: ``p~_i - o_c(i)``, weight ``w_cd / P`` each;
    * Chamfer, observation sample -> warped prior: ``p~_c(m) - o_m``, weight ``w_cd / M``;
    * ARAP per edge ``(j, k)``: ``R_j (n_k - n_j) + n_j + t_j - n_k - t_k``, weight
      ``w_arap e_jk / J``;
    * Laplacian per point: ``L(P~)_i - L(P)_i``, weight ``w_lap / P``.
    """

    def __init__(self, points, observation, graph, config, rng):
        self.config = config
        self.rng = rng
        self.points = points
        self.obs = observation
        self.obs_tree = Neighbours(observation)
        self.nodes = graph.nodes
        self.index = graph.anchor_index
        self.weight = graph.anchor_weight
        self.edges = graph.edges
        self.edge_offsets = graph.nodes[graph.edges] - graph.nodes[:, None, :]  # (J, k, 3)
        n_nodes, n_pts = len(graph.nodes), len(points)
        self.n_nodes = n_nodes
        self.local = points[:, None, :] - graph.nodes[self.index]  # p_i - n_k, (P, K, 3)
        k = self.index.shape[1]
        # warp Jacobian pattern: row 3 i + a; per (i, anchor, a) columns 6 k + (0, 1, 2, 3 + a)
        rows = np.broadcast_to((3 * np.arange(n_pts))[:, None, None, None] + np.arange(3)[None, None, :, None],
                               (n_pts, k, 3, 4))
        base = 6 * self.index[:, :, None, None]
        cols = base + np.concatenate([np.broadcast_to(np.arange(3), (3, 3)), 3 + np.arange(3)[:, None]], 1)[None, None]
        self.j_rows, self.j_cols = rows.ravel(), cols.ravel()
        self.shape = (3 * n_pts, 6 * n_nodes)
        # ARAP Jacobian pattern: row 3 e + a; columns 6 j + (0, 1, 2), 6 j + 3 + a, 6 k + 3 + a
        n_edges = self.edges.size
        self.edge_j = np.repeat(np.arange(n_nodes), self.edges.shape[1])
        self.edge_k = self.edges.ravel()
        self.edge_w = (config.w_arap * graph.edge_weights.ravel() / n_nodes)
        erow = (3 * np.arange(n_edges))[:, None, None] + np.arange(3)[None, :, None]
        ecols = np.concatenate([
            np.broadcast_to(6 * self.edge_j[:, None, None] + np.arange(3)[None, None, :], (n_edges, 3, 3)),
            (6 * self.edge_j[:, None] + 3 + np.arange(3))[:, :, None],
            (6 * self.edge_k[:, None] + 3 + np.arange(3))[:, :, None],
        ], 2)
        self.e_rows = np.broadcast_to(erow, (n_edges, 3, 5)).ravel()
        self.e_cols = ecols.ravel()
        self.e_shape = (3 * n_edges, 6 * n_nodes)
        # Laplacian: L = I - mean over the neighbours, on the undeformed sample
        lk = min(config.laplacian_k, n_pts - 1)
        self.lap = None
        if lk >= 1 and config.w_laplacian > 0:
            nb = Neighbours(points).query(points, k=lk + 1)[1][:, 1:].reshape(n_pts, lk)
            lap = _umbrella_laplacian(nb)
            self.lap = sparse.kron(lap, sparse.identity(3), format="csr")  # rows 3 i + a
            self.lap_rest = (lap @ points)
            self.lap_gram = (config.w_laplacian / n_pts) * (self.lap.T @ self.lap).tocsr()
        self.pairs = None

    # -- state: rotations (J, 3, 3), translations (J, 3) metres
    def warp(self, rotations, translations):
        """Eq. (1) for the sample and the rotated local offsets ``q (P, K, 3)``."""
        q = np.einsum("pkab,pkb->pka", rotations[self.index], self.local)
        moved = q + (self.nodes + translations)[self.index]
        return (self.weight[..., None] * moved).sum(1), q

    def refresh(self, rotations, translations):
        """KD-tree correspondences at the current warp."""
        warped, _ = self.warp(rotations, translations)
        n_obs = min(self.config.chamfer_samples, len(self.obs))
        obs_idx = self.rng.choice(len(self.obs), n_obs, replace=False)
        to_obs = self.obs_tree.query(warped)[1]
        to_prior = Neighbours(warped).query(self.obs[obs_idx])[1]
        self.pairs = (to_obs, obs_idx, to_prior)

    def _arap_residual(self, rotations, translations):
        rotated = np.einsum("jab,jkb->jka", rotations, self.edge_offsets)
        res = rotated - self.edge_offsets + translations[:, None, :] - translations[self.edges]
        return res.reshape(-1, 3), rotated.reshape(-1, 3)

    def energy(self, rotations, translations):
        """Eq. (2) at fixed correspondences, m^2 (the value :meth:`_Problem.loss` computes)."""
        config = self.config
        warped, _ = self.warp(rotations, translations)
        to_obs, obs_idx, to_prior = self.pairs
        cd = ((warped - self.obs[to_obs]) ** 2).sum(1).mean() \
            + ((warped[to_prior] - self.obs[obs_idx]) ** 2).sum(1).mean()
        total = config.w_chamfer * cd
        if self.edges.shape[1]:
            res, _ = self._arap_residual(rotations, translations)
            total += (self.edge_w * (res**2).sum(1)).sum()
        if self.lap is not None:
            lap = (self.lap @ warped.ravel()).reshape(-1, 3) - self.lap_rest
            total += self.config.w_laplacian * (lap**2).sum(1).mean()
        return float(total)

    def normal_equations(self, rotations, translations):
        """``H = J^T W J`` (CSR, ``6J x 6J``) and ``g = J^T W r`` (``6J``) at the current state.

        The energy is ``sum W r^2``, so ``g`` is half its gradient and ``H`` half its
        Gauss-Newton Hessian; the step solves ``(H + damping) x = -g``.
        """
        config = self.config
        warped, q = self.warp(rotations, translations)
        to_obs, obs_idx, to_prior = self.pairs
        n_pts = len(self.points)
        values = np.concatenate(
            [_skew_rows(q), np.ones(q.shape[:2] + (3, 1))], 3
        ) * self.weight[:, :, None, None]  # (P, K, 3, 4)
        jac = sparse.csr_matrix((values.ravel(), (self.j_rows, self.j_cols)), shape=self.shape)
        jac_t = sparse.csr_matrix((values.ravel(), (self.j_cols, self.j_rows)), shape=self.shape[::-1])
        # Chamfer: per-point weights (both directions) and the weighted residual sum
        sa, sb = config.w_chamfer / n_pts, config.w_chamfer / len(obs_idx)
        point_w = np.full(n_pts, sa) + sb * np.bincount(to_prior, minlength=n_pts)
        wres = sa * (warped - self.obs[to_obs])
        np.add.at(wres, to_prior, sb * (warped[to_prior] - self.obs[obs_idx]))
        point_w = np.repeat(point_w, 3)
        wres = wres.ravel()
        if self.lap is not None:
            # exact gradient; in H the Laplacian Gram matrix is either kept (couples every node
            # pair within two point neighbourhoods) or replaced by its diagonal (much sparser H)
            wres = wres + self.lap_gram @ (warped.ravel() - self.points.ravel())
            if config.laplacian_hessian == "diagonal":
                point_w = point_w + self.lap_gram.diagonal()
        data_w = sparse.diags(point_w, format="csr")
        if self.lap is not None and config.laplacian_hessian == "full":
            data_w = data_w + self.lap_gram
        hess = jac_t @ (data_w @ jac)
        grad = jac_t @ wres
        if self.edges.shape[1]:
            res, rotated = self._arap_residual(rotations, translations)
            ones = np.ones((len(res), 3, 1))
            ev = np.concatenate([_skew_rows(rotated), ones, -ones], 2)
            ew = np.repeat(self.edge_w, 3)
            ejac = sparse.csr_matrix((ev.ravel(), (self.e_rows, self.e_cols)), shape=self.e_shape)
            ejac_t = sparse.csr_matrix(((ev * ew.reshape(-1, 3, 1)).ravel(), (self.e_cols, self.e_rows)),
                                       shape=self.e_shape[::-1])
            hess = hess + ejac_t @ ejac
            grad = grad + ejac_t @ res.ravel()
        return hess, grad


def _solve_damped(hess, grad, damping, method):
    """Solve ``(H + damping diag(H) + tiny) x = -g``; splu or Jacobi-preconditioned CG."""
    diag = hess.diagonal()
    shift = damping * diag + 1e-12 * max(float(diag.max()), 1e-30)
    system = hess + sparse.diags(shift, format="csr")
    if method == "cg":
        from scipy.sparse.linalg import cg, LinearOperator

        inv = 1.0 / (diag + shift)
        pre = LinearOperator(system.shape, matvec=lambda v: inv * v)
        x, _ = cg(system, -grad, M=pre, rtol=1e-4, maxiter=200)
        return x
    from scipy.sparse.linalg import splu

    return splu(system.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(-grad)


def _rotvec_matrices(omega: np.ndarray) -> np.ndarray:
    """Rodrigues for ``omega (J, 3)`` float64 numpy -> ``(J, 3, 3)`` (via :func:`so3_exp`)."""
    return so3_exp(torch.as_tensor(omega, dtype=torch.float64)).numpy()


# ---------------------------------------------------------------------------------------------
# Registration


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("config.device is 'cuda' but torch reports no CUDA device")
    return torch.device(name)


class _Problem:
    """The ED loss of one prior/observation pair on one device (float32 tensors)."""

    def __init__(self, prior_sub, observation, graph, config, device, rng):
        self.device = device
        as_t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=device)  # noqa: E731
        self.points = as_t(prior_sub)
        self.obs = as_t(observation)
        self.rng = rng
        # Laplacian neighbourhoods on the undeformed (sub)sampled prior: first-order umbrella
        lk = min(config.laplacian_k, len(prior_sub) - 1)
        if lk >= 1:
            _, nb = Neighbours(prior_sub).query(prior_sub, k=lk + 1)
            self.lap_nb = as_t(nb[:, 1:].reshape(len(prior_sub), lk), torch.int64)
            self.lap_rest = self._laplacian(self.points)
        else:
            self.lap_nb = None
        self.obs_tree = Neighbours(observation)
        self.obs_np = observation
        self.lap_ops = {}
        if self.lap_nb is not None and config.gradient == "analytic" and config.correspondences == "kdtree":
            lap = _umbrella_laplacian(self.lap_nb.cpu().numpy())
            self.lap_ops = {name: _torch_csr(m, device) for name, m in (("lap", lap), ("lap_t", lap.T.tocsr()))}
        self._use_graph(graph, config)

    def _use_graph(self, graph, config):
        """The graph-dependent state: nodes, anchors, edges, units, the analytic operators."""
        self.config = config
        as_t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=self.device)  # noqa: E731
        self.nodes = as_t(graph.nodes)
        self.anchor_index = as_t(graph.anchor_index, torch.int64)
        self.anchor_weight = as_t(graph.anchor_weight)
        self.edges = as_t(graph.edges, torch.int64)
        self.edge_weights = as_t(graph.edge_weights)
        self.edge_offsets = self.nodes[self.edges] - self.nodes[:, None, :]  # (J, k, 3)
        # lbfgs works in node-voxel units of translation, which balances it against radians; the
        # others in metres at plant scale 1 (so Adam's step and LM's damping follow the plant)
        self.t_unit = config.length(config.node_voxel) if config.optimizer == "lbfgs" else config.scale
        self.loss_unit = self.t_unit**2
        self.pairs = None
        self.trim = None
        self.ops = self.targets = None
        if config.gradient == "analytic" and config.correspondences == "kdtree":
            self._build_operators()

    def on_graph(self, graph, config) -> "_Problem":
        """The same points, observation and Laplacian on another graph (the coarse stage)."""
        other = copy.copy(self)
        other._use_graph(graph, config)
        return other

    def _laplacian(self, x):
        return x - x[self.lap_nb].mean(1)

    def transforms(self, omega, tau):
        """Node rotations ``(J, 3, 3)`` and translations ``(J, 3)`` in metres."""
        return so3_exp(omega), tau * self.t_unit

    def warp(self, rotations, translations, index=None):
        pts = self.points if index is None else self.points[index]
        ai = self.anchor_index if index is None else self.anchor_index[index]
        aw = self.anchor_weight if index is None else self.anchor_weight[index]
        return _warp(pts, self.nodes, ai, aw, rotations, translations)

    def arap(self, rotations, translations):
        """ED regulariser: sum_k w_jk |R_j (n_k - n_j) + n_j + t_j - (n_k + t_k)|^2, mean over j."""
        if self.edges.shape[1] == 0:
            return rotations.new_zeros(())
        # R_j (n_k - n_j) + t_j - t_k - (n_k - n_j), with the offsets precomputed
        rotated = (rotations[:, None, :, :] * self.edge_offsets[:, :, None, :]).sum(-1)
        moved = translations.index_select(0, self.edges.reshape(-1)).view(*self.edges.shape, 3)
        residual = rotated - self.edge_offsets + translations[:, None, :] - moved
        return (self.edge_weights * (residual**2).sum(-1)).sum(1).mean()

    def laplacian(self, rotations, translations, warped=None):
        """Change of the umbrella Laplacian, mean |L(P~)_i - L(P)_i|^2 (zero for a rigid move).

        With ``warped`` (all optimisation points) it is exact; otherwise it is sampled on
        ``chamfer_samples`` points, warping only them and their neighbours.
        """
        if self.lap_nb is None:
            return rotations.new_zeros(())
        if warped is not None:
            return ((self._laplacian(warped) - self.lap_rest) ** 2).sum(-1).mean()
        n = min(self.config.chamfer_samples, len(self.points))
        idx = torch.as_tensor(self.rng.choice(len(self.points), n, replace=False), device=self.device)
        nb = self.lap_nb[idx]
        centre = self.warp(rotations, translations, idx)
        around = self.warp(rotations, translations, nb.reshape(-1)).reshape(*nb.shape, 3)
        lap = centre - around.mean(1)
        return ((lap - self.lap_rest[idx]) ** 2).sum(-1).mean()

    def refresh(self, omega, tau):
        """Fix KD-tree correspondences at the current warp (the 'kdtree' mode)."""
        with torch.no_grad():
            rotations, translations = self.transforms(omega, tau)
            if self.ops is not None:
                warped = self._warp_csr(rotations, translations)
            else:
                warped = self.warp(rotations, translations)
            warped = warped.cpu().numpy().astype(np.float64)
        n_obs = min(self.config.chamfer_samples, len(self.obs_np))
        obs_idx = self.rng.choice(len(self.obs_np), n_obs, replace=False)
        to_obs = self.obs_tree.query(warped)[1]
        to_prior = Neighbours(warped).query(self.obs_np[obs_idx])[1]
        dev = self.device
        if self.config.chamfer_trim is not None:
            dist = np.linalg.norm(warped - self.obs_np[to_obs], axis=1)
            self.trim = torch.as_tensor(dist <= self.config.length(self.config.chamfer_trim), dtype=torch.float32, device=dev)
        self.pairs = (
            torch.as_tensor(to_obs, dtype=torch.int64, device=dev),
            torch.as_tensor(obs_idx, dtype=torch.int64, device=dev),
            torch.as_tensor(to_prior, dtype=torch.int64, device=dev),
        )
        if self.ops is not None:
            self._set_targets(to_obs, obs_idx, to_prior)

    def chamfer(self, rotations, translations):
        """Symmetric Chamfer of mean squared NN distances (sum of both directions), m^2.

        Returns ``(value, warped)``; ``warped`` is the full warped point set when it was
        computed on the way (kdtree mode), else None.
        """
        if self.config.correspondences == "kdtree":
            warped = self.warp(rotations, translations)
            to_obs, obs_idx, to_prior = self.pairs
            d2 = ((warped - self.obs[to_obs]) ** 2).sum(-1)
            a = d2.mean() if self.trim is None else (d2 * self.trim).sum() / self.trim.sum().clamp(min=1)
            b = ((self.obs[obs_idx] - warped[to_prior]) ** 2).sum(-1).mean()
            return a + b, warped
        n = self.config.chamfer_samples
        pick = lambda size: torch.as_tensor(  # noqa: E731
            self.rng.choice(size, min(n, size), replace=False), device=self.device
        )
        warped_s = self.warp(rotations, translations, pick(len(self.points)))
        d2 = torch.cdist(warped_s, self.obs[pick(len(self.obs_np))]) ** 2
        return d2.min(1).values.mean() + d2.min(0).values.mean(), None

    def loss(self, omega, tau):
        """Eq. (2) in m^2."""
        config = self.config
        rotations, translations = self.transforms(omega, tau)
        cd, warped = self.chamfer(rotations, translations)
        total = config.w_arap * self.arap(rotations, translations) + config.w_chamfer * cd
        if config.w_laplacian > 0:
            with torch.set_grad_enabled(config.laplacian_acts and torch.is_grad_enabled()):
                # released behaviour (laplacian_acts=False): the value counts, no gradient
                lap = self.laplacian(rotations, translations, warped)
            total = total + config.w_laplacian * lap
        return total


    def _build_operators(self):
        """Sparse (CSR) operators of the analytic gradient, built once per problem.

        ``blend (P x J)`` holds the anchor weights, so ``blend @ table`` is eq. (1)'s blend of
        the per-node ``(J, 12)`` table and ``blend^T @ g`` pulls a per-point gradient back;
        ``lap (P x P)``, the umbrella Laplacian ``I - mean over neighbours``, is built once in
        ``__init__`` (it does not depend on the graph); ``diff
        (J k x J)`` maps node translations to the ARAP edge differences ``t_j - t_m``. CSR
        products are an order of magnitude cheaper than ``index_add_`` / gathers on CPU and run
        the same on CUDA.
        """
        n_nodes = len(self.nodes)
        blend = _anchor_matrix(self.anchor_index.cpu().numpy(), self.anchor_weight.cpu().numpy(), n_nodes)
        ops = {"blend": blend, "blend_t": blend.T.tocsr()}
        edges = self.edges.cpu().numpy()
        if edges.shape[1]:
            rows = np.arange(edges.size)
            diff = sparse.csr_matrix(
                (np.concatenate([np.ones(edges.size), -np.ones(edges.size)]),
                 (np.concatenate([rows, rows]), np.concatenate([np.repeat(np.arange(n_nodes), edges.shape[1]),
                                                                edges.ravel()]))),
                shape=(edges.size, n_nodes))
            ops.update(diff=diff, diff_t=diff.T.tocsr())
        self.ops = {**self.lap_ops, **{name: _torch_csr(m, self.device) for name, m in ops.items()}}

    def _set_targets(self, to_obs, obs_idx, to_prior):
        """Per-refresh constants of the analytic gradient: matched observation points and the
        ``(M x P)`` selection of the prior points nearest to the observation samples."""
        n_pts, n_obs = len(self.points), len(to_prior)
        order = np.argsort(to_prior, kind="stable")
        starts = np.concatenate([[0], np.cumsum(np.bincount(to_prior, minlength=n_pts))])
        ones = np.ones(n_obs)
        self.targets = (
            self.obs[torch.as_tensor(to_obs, device=self.device)],
            self.obs[torch.as_tensor(obs_idx, device=self.device)],
            _torch_csr((np.arange(n_obs + 1), to_prior, ones), (n_obs, n_pts), self.device),
            _torch_csr((starts, order, ones), (n_pts, n_obs), self.device),
        )

    def _warp_csr(self, rotations, translations):
        """Eq. (1) for the optimisation points through the ``(J, 12)`` table
        ``[R_j, n_j + t_j - R_j n_j]`` and the CSR anchor-weight matrix."""
        offsets = self.nodes + translations - torch.bmm(rotations, self.nodes[:, :, None])[..., 0]
        blend = self.ops["blend"] @ torch.cat([rotations.reshape(-1, 9), offsets], 1)
        return torch.bmm(blend[:, :9].view(-1, 3, 3), self.points[:, :, None])[..., 0] + blend[:, 9:]

    def loss_and_grad(self, omega, tau):
        """Eq. (2) in m^2 and its gradient ``(d/d omega, d/d tau)``, without autograd.

        'kdtree' correspondences only. One forward pass and one hand-written reverse pass:
        the per-point gradient ``G = dL/dp~`` (Chamfer both ways, Laplacian through ``L^T``)
        is pulled back through eq. (1) to the ``(J, 12)`` table of blended rotations and
        offsets by one sparse product, the ARAP term adds its own, and the rotation part
        reaches the axis-angle through the left Jacobian of SO(3):
        ``dL/d omega = J_l(omega)^T vee(G_R R^T)`` with ``vee(M) = (M21 - M12, M02 - M20,
        M10 - M01)``. The same numbers as :meth:`loss` with ``backward()`` (tested), several
        times cheaper than autograd on these small tensors.
        """
        config, ops = self.config, self.ops
        rotations, left_jac = _so3_exp_and_left_jacobian(omega)
        translations = tau * self.t_unit
        pts, nodes = self.points, self.nodes
        n_pts, n_nodes = len(pts), len(nodes)
        warped = self._warp_csr(rotations, translations)
        # Chamfer, both directions, and its gradient on the warped points
        obs_a, obs_b, pick, pick_t = self.targets
        diff_a = warped - obs_a
        diff_b = pick @ warped - obs_b
        n_obs = len(obs_b)
        if self.trim is None:
            cd_a = (diff_a * diff_a).sum() / n_pts
            grad = diff_a * (2.0 * config.w_chamfer / n_pts)
        else:
            norm = self.trim.sum().clamp(min=1)
            cd_a = ((diff_a * diff_a).sum(-1) * self.trim).sum() / norm
            grad = diff_a * (self.trim[:, None] * (2.0 * config.w_chamfer / norm))
        cd_b = (diff_b * diff_b).sum() / n_obs
        grad = grad + pick_t @ (diff_b * (2.0 * config.w_chamfer / n_obs))
        total = config.w_chamfer * (cd_a + cd_b)
        if config.w_laplacian > 0 and self.lap_nb is not None:
            dev = ops["lap"] @ warped - self.lap_rest
            total = total + config.w_laplacian * (dev * dev).sum() / n_pts
            if config.laplacian_acts:
                grad = grad + ops["lap_t"] @ (dev * (2.0 * config.w_laplacian / n_pts))
        # pull back through eq. (1) to the table
        per_point = torch.cat([torch.bmm(grad[:, :, None], pts[:, None, :]).reshape(-1, 9), grad], 1)
        g_table = ops["blend_t"] @ per_point
        g_trans = g_table[:, 9:]
        g_rot = g_table[:, :9].view(-1, 3, 3) - torch.bmm(g_trans[:, :, None], nodes[:, None, :])
        if config.w_arap > 0 and "diff" in ops:
            k = self.edges.shape[1]
            rotated = torch.bmm(self.edge_offsets, rotations.transpose(1, 2))  # R_j e_jk, (J, k, 3)
            residual = rotated - self.edge_offsets + (ops["diff"] @ translations).view(n_nodes, k, 3)
            total = total + config.w_arap * (self.edge_weights * (residual * residual).sum(-1)).sum() / n_nodes
            q = residual * (self.edge_weights[..., None] * (2.0 * config.w_arap / n_nodes))
            g_rot = g_rot + torch.bmm(q.transpose(1, 2), self.edge_offsets)
            g_trans = g_trans + ops["diff_t"] @ q.reshape(-1, 3)
        m = torch.bmm(g_rot, rotations.transpose(1, 2))
        vee = torch.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1)
        g_omega = torch.bmm(left_jac.transpose(1, 2), vee[:, :, None])[..., 0]  # J_l^T vee
        return total, g_omega, g_trans * self.t_unit


def _torch_csr(matrix, shape_or_device, device=None) -> torch.Tensor:
    """A float32 torch CSR tensor with int32 indices (the fast path of CPU sparse products).

    ``_torch_csr(scipy_csr, device)`` or ``_torch_csr((indptr, indices, data), shape, device)``.
    """
    if device is None:
        matrix, device = matrix.tocsr(), shape_or_device
        indptr, indices, data, shape = matrix.indptr, matrix.indices, matrix.data, matrix.shape
    else:
        (indptr, indices, data), shape = matrix, shape_or_device
    with warnings.catch_warnings():  # "sparse CSR support is in beta": products are all we use
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(
            torch.as_tensor(indptr, dtype=torch.int32), torch.as_tensor(indices, dtype=torch.int32),
            torch.as_tensor(data, dtype=torch.float32), size=shape, check_invariants=False,
        ).to(device)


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


def register(
    prior: np.ndarray,
    observation: np.ndarray,
    *,
    config: RegistrationConfig | None = None,
) -> RegistrationResult:
    """Bend ``prior (N, 3)`` onto ``observation (M, 3)`` (same world frame, metres).

    Raises ``ValueError`` for malformed clouds or an observation with fewer than
    ``config.min_observation_points`` points, :class:`RegistrationError` when the two clouds
    do not overlap at all or the loss becomes NaN. A diverging loss stops the optimisation and
    returns the best warp seen with ``converged=False, low_confidence=True``.
    """
    config = get_profile("default") if config is None else config
    prior = validate_points(prior, "prior", min_points=1)
    observation = validate_points(
        observation, "observation", min_points=config.min_observation_points
    )
    start = time.perf_counter()
    device = _device(config.device)
    if device.type == "cpu" and config.threads is not None and torch.get_num_threads() != config.threads:
        torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)

    # 1. the graph on the whole prior, anchors for the points that take part in the optimisation
    sub = _subsample(prior, config.max_prior_points, rng)
    graph = build_graph(prior, sub, config)
    _check_overlap(graph.nodes, observation, config.length(config.no_overlap_margin + config.node_voxel))
    sigma = config.length(config.anchor_sigma)
    if config.optimizer == "gauss_newton":
        if config.correspondences != "kdtree":
            raise ValueError("config.correspondences must be 'kdtree' with optimizer 'gauss_newton'")
        lsq = _LeastSquares(sub, observation, graph, config, rng)
        rotations, translations, iterations, converged, message = _run_gauss_newton(lsq)
    else:
        problem = _Problem(sub, observation, graph, config, device, rng)
        coarse_iterations = 0
        if config.coarse_iterations > 0 and config.optimizer == "lbfgs":
            # 2a. a coarse graph first: large motions cross it in a few iterations
            omega, tau, coarse_iterations = _coarse_start(sub, graph, problem, config)
        else:
            omega = torch.zeros((len(graph.nodes), 3), dtype=torch.float32, device=device)
            tau = torch.zeros_like(omega)
        omega.requires_grad_(True)
        tau.requires_grad_(True)

        # 2. optimise the node transforms
        run = _run_adam if config.optimizer == "adam" else _run_lbfgs
        omega_best, tau_best, iterations, converged, message = run(problem, omega, tau)
        iterations += coarse_iterations
        rotations = so3_exp(omega_best.double()).cpu().numpy()
        translations = (tau_best.double() * problem.t_unit).cpu().numpy()

    # 3. warp every prior point once with the best node transforms (float64)
    warped = apply_warp(
        prior, graph.nodes, rotations, translations,
        anchors=config.anchors, sigma=sigma,
    )

    # 4. quality figures on at most `metric_points` points of each cloud
    metric_rng = np.random.default_rng(config.seed + 1)
    keep = _subsample(np.arange(len(prior)), config.metric_points, metric_rng)
    obs_m = _subsample(observation, config.metric_points, metric_rng)
    obs_tree = Neighbours(obs_m)
    before = symmetric_chamfer(prior[keep], obs_m, tree_b=obs_tree)
    after_tree = Neighbours(warped[keep])
    after = symmetric_chamfer(warped[keep], obs_m, tree_a=after_tree, tree_b=obs_tree)
    near = after_tree.query(obs_m)[0] < config.length(config.overlap_distance)
    explained = float(near.mean())
    low = explained < config.min_overlap or "diverged" in message
    if explained < config.min_overlap:
        message += f"; only {explained:.0%} of the observation lies near the warped prior"
    return RegistrationResult(
        warped=warped,
        chamfer_before=before,
        chamfer_after=after,
        iterations=iterations,
        seconds=time.perf_counter() - start,
        converged=converged,
        low_confidence=bool(low),
        message=message,
        profile=config.name,
    )


def _coarse_start(points, graph, problem, config):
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
    factor = config.coarse_factor
    coarse_config = config.model_copy(update={
        "node_voxel": config.node_voxel * factor, "anchor_sigma": config.anchor_sigma * factor,
        "iterations": config.coarse_iterations,
    })
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=problem.device)  # noqa: E731
    coarse_nodes = voxel_nodes(graph.nodes, coarse_config.length(coarse_config.node_voxel))
    if len(coarse_nodes) < 2:
        zeros = as_t(np.zeros((len(graph.nodes), 3)))
        return zeros, zeros.clone(), 0
    coarse = problem.on_graph(graph_on_nodes(coarse_nodes, points, coarse_config), coarse_config)
    zeros = as_t(np.zeros((len(coarse_nodes), 3)))
    omega_c, tau_c, iterations, _, _ = _run_lbfgs(coarse, zeros, zeros.clone())
    # the coarse warp at the fine nodes: blended linear part and moved position
    linear, moved = _blend_warp(
        graph.nodes, coarse_nodes, so3_exp(omega_c.double()).cpu().numpy(),
        (tau_c.double() * coarse.t_unit).cpu().numpy(),
        coarse_config.anchors, coarse_config.length(coarse_config.anchor_sigma),
    )
    omega = Rotation.from_matrix(linear).as_rotvec()  # nearest rotation of each blend
    return as_t(omega), as_t((moved - graph.nodes) / problem.t_unit), iterations


def _nan_error(iteration: int) -> RegistrationError:
    return RegistrationError(f"the registration loss became NaN or Inf at iteration {iteration}")


def _run_adam(problem: _Problem, omega, tau):
    config = problem.config
    opt = torch.optim.Adam([omega, tau], lr=config.learning_rate)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=config.lr_decay)
    best = (math.inf, omega.detach().clone(), tau.detach().clone())
    for it in range(1, config.iterations + 1):
        if config.correspondences == "kdtree":
            problem.refresh(omega, tau)
        opt.zero_grad()
        loss = problem.loss(omega, tau)
        value = float(loss.detach())
        if not math.isfinite(value):
            raise _nan_error(it)
        if value < best[0]:
            best = (value, omega.detach().clone(), tau.detach().clone())
        elif value > config.divergence_factor * best[0]:
            return best[1], best[2], it, False, f"diverged at iteration {it} (loss rising)"
        if value < config.loss_tolerance * config.scale**2:
            return best[1], best[2], it, True, f"loss below {config.loss_tolerance:g}"
        loss.backward()
        opt.step()
        sched.step()
    return best[1], best[2], config.iterations, False, "iteration budget used"


def _run_lbfgs(problem: _Problem, omega, tau):
    """Outer iterations of (refresh correspondences, ``inner_iterations`` L-BFGS steps).

    The node transforms are one flat vector ``[omega (J x 3), tau (J x 3)]``; the loss is
    scaled by ``problem.loss_unit`` (translations in node-voxel units balance radians).
    Returns the lowest loss seen at refreshed correspondences.
    """
    config = problem.config
    n_nodes = omega.shape[0]
    x = torch.cat([omega.detach().reshape(-1), tau.detach().reshape(-1)])
    analytic = config.gradient == "analytic" and config.correspondences == "kdtree"

    def fun(flat):
        o, t = flat[: 3 * n_nodes].view(n_nodes, 3), flat[3 * n_nodes :].view(n_nodes, 3)
        if analytic:
            with torch.no_grad():
                loss, g_o, g_t = problem.loss_and_grad(o, t)
            grad = torch.cat([g_o.reshape(-1), g_t.reshape(-1)])
        else:
            leaf = flat.detach().requires_grad_(True)
            loss = problem.loss(leaf[: 3 * n_nodes].view(n_nodes, 3), leaf[3 * n_nodes :].view(n_nodes, 3))
            (grad,) = torch.autograd.grad(loss, leaf)
        return float(loss.detach()) / problem.loss_unit, grad / problem.loss_unit

    def split(flat):
        return flat[: 3 * n_nodes].view(n_nodes, 3).clone(), flat[3 * n_nodes :].view(n_nodes, 3).clone()

    previous = math.inf
    best = (math.inf, x.clone())
    memory: list = []
    for it in range(1, config.iterations + 1):
        problem.refresh(*split(x))
        if config.reset_history:
            memory.clear()  # the correspondences changed: a fresh curvature history
        value, grad = fun(x)
        if not math.isfinite(value):
            raise _nan_error(it)
        if value < best[0]:
            best = (value, x.clone())
        elif value > config.divergence_factor * best[0]:
            return *split(best[1]), it, False, f"diverged at iteration {it} (loss rising)"
        if value * problem.loss_unit < config.loss_tolerance * config.scale**2:
            return *split(best[1]), it, True, f"loss below {config.loss_tolerance:g}"
        if abs(previous - value) < config.relative_tolerance * previous:
            return *split(best[1]), it, True, f"loss change below {config.relative_tolerance:g}"
        previous = value
        x = _lbfgs(fun, x, value, grad, config.inner_iterations, memory, budget=config.inner_evaluations)
        if not torch.isfinite(x).all():
            raise _nan_error(it)
    # score the last step's parameters at fresh correspondences
    problem.refresh(*split(x))
    value, _ = fun(x)
    if math.isfinite(value) and value < best[0]:
        best = (value, x.clone())
    return *split(best[1]), config.iterations, False, "iteration budget used"


def _lbfgs(fun, x, f, g, steps: int, memory: list, size: int = 10, budget: int | None = None) -> torch.Tensor:
    """``steps`` limited-memory BFGS iterations from ``x`` (loss ``f``, gradient ``g``).

    ``fun(x) -> (loss float, gradient)``; ``memory`` holds the curvature pairs
    ``(s, y, 1 / y.s)`` (at most ``size``, updated in place). Directions by the two-loop
    recursion with the initial scaling ``s.y / y.y``; without history a gradient step of
    length ``min(1, 1/|g|_1)``; steps by a strong-Wolfe line search. Stops early when the
    gradient (max-norm) is below 1e-9 or a step moves no coordinate by more than 1e-12, or
    once ``budget`` loss evaluations were spent (None: no limit).
    """
    spent = 0
    for _ in range(steps):
        if budget is not None and spent >= budget:
            break
        if float(g.abs().max()) <= 1e-9:
            break
        if memory:
            q = -g
            alphas = []
            for s, y, rho in reversed(memory):
                a = rho * float(torch.dot(s, q))
                q = q - a * y
                alphas.append(a)
            s, y, _ = memory[-1]
            q = q * (float(torch.dot(s, y)) / float(torch.dot(y, y)))
            for (s, y, rho), a in zip(memory, reversed(alphas)):
                q = q + (a - rho * float(torch.dot(y, q))) * s
            direction, t = q, 1.0
        slope = float(torch.dot(g, direction)) if memory else 0.0
        if slope > -1e-20:  # no history, or not a descent direction (rounding): a gradient step
            memory.clear()
            direction, t = -g, min(1.0, 1.0 / float(g.abs().sum()))
            slope = float(torch.dot(g, direction))
        limit = 25 if budget is None else max(1, budget - spent)
        t, f_new, g_new, evals = _strong_wolfe(fun, x, f, g, direction, slope, t, max_evals=limit)
        spent += evals
        step = t * direction
        x = x + step
        y = g_new - g
        ys = float(torch.dot(y, step))
        if ys > 1e-10:
            if len(memory) == size:
                memory.pop(0)
            memory.append((step, y, 1.0 / ys))
        converged = float(step.abs().max()) <= 1e-12 or abs(f_new - f) < 1e-12
        f, g = f_new, g_new
        if converged:
            break
    return x


def _strong_wolfe(fun, x, f0, g0, direction, slope0, t, c1=1e-4, c2=0.9, max_evals=25):
    """A step ``t`` along ``direction`` meeting the strong Wolfe conditions (or the best
    point found within ``max_evals`` evaluations): bracketing by extrapolation, then
    sectioning with safeguarded cubic interpolation (Nocedal & Wright, Algorithms 3.5, 3.6).
    Returns ``(t, f(x + t d), grad(x + t d), evaluations)``.
    """
    def at(step):
        f, g = fun(x + step * direction)
        return step, f, g, float(torch.dot(g, direction))

    lo = (0.0, f0, g0, slope0)
    evals = 0
    hi = None
    while evals < max_evals:
        cur = at(t)
        evals += 1
        _, f, _, slope = cur
        if not math.isfinite(f):
            hi = cur
            break
        if f > f0 + c1 * t * slope0 or (evals > 1 and f >= lo[1]):
            hi = cur
            break
        if abs(slope) <= -c2 * slope0:
            return cur[0], cur[1], cur[2], evals
        if slope >= 0:
            lo, hi = cur, lo
            break
        previous, lo = lo, cur
        t = _cubic_minimum(previous, cur, t + 0.01 * (t - previous[0]), 10 * t)
    else:
        return lo[0], lo[1], lo[2], evals
    while evals < max_evals:
        width = abs(hi[0] - lo[0])
        if width * float(direction.abs().max()) < 1e-12:
            break
        left, right = min(lo[0], hi[0]), max(lo[0], hi[0])
        if not math.isfinite(hi[1]):
            t = 0.5 * (lo[0] + hi[0])
        else:
            t = _cubic_minimum(lo, hi, left + 0.1 * width, right - 0.1 * width)
        cur = at(t)
        evals += 1
        _, f, _, slope = cur
        if not math.isfinite(f) or f > f0 + c1 * t * slope0 or f >= lo[1]:
            hi = cur
        else:
            if abs(slope) <= -c2 * slope0:
                return cur[0], cur[1], cur[2], evals
            if slope * (hi[0] - lo[0]) >= 0:
                hi = lo
            lo = cur
    if lo[0] == 0.0:  # no decrease found: stay
        return 0.0, f0, g0, evals
    return lo[0], lo[1], lo[2], evals


def _cubic_minimum(a, b, lower, upper):
    """Minimiser of the cubic through ``(t, f, slope)`` points ``a`` and ``b``, clamped to
    ``[lower, upper]`` (their midpoint when the cubic has no minimum)."""
    (t1, f1, d1), (t2, f2, d2) = (a[0], a[1], a[3]), (b[0], b[1], b[3])
    if t1 == t2:
        return 0.5 * (lower + upper)
    e1 = d1 + d2 - 3 * (f1 - f2) / (t1 - t2)
    disc = e1 * e1 - d1 * d2
    if disc < 0 or not math.isfinite(disc):
        return 0.5 * (lower + upper)
    e2 = math.copysign(math.sqrt(disc), t2 - t1)
    denom = d2 - d1 + 2 * e2
    if denom == 0:
        return 0.5 * (lower + upper)
    t = t2 - (t2 - t1) * (d2 + e2 - e1) / denom
    return min(max(t, lower), upper) if math.isfinite(t) else 0.5 * (lower + upper)


def _run_gauss_newton(problem: _LeastSquares):
    """Levenberg-Marquardt with KD-tree correspondences refreshed before every step.

    Returns ``(rotations (J, 3, 3), translations (J, 3) m, iterations, converged, message)``
    of the lowest loss seen at refreshed correspondences.
    """
    config = problem.config
    n_nodes = problem.n_nodes
    rotations = np.broadcast_to(np.eye(3), (n_nodes, 3, 3)).copy()
    translations = np.zeros((n_nodes, 3))
    damping = config.lm_damping
    previous = math.inf
    best = (math.inf, rotations, translations)
    for it in range(1, config.iterations + 1):
        problem.refresh(rotations, translations)
        value = problem.energy(rotations, translations)
        if not math.isfinite(value):
            raise _nan_error(it)
        if value < best[0]:
            best = (value, rotations, translations)
        elif value > config.divergence_factor * best[0]:
            return best[1], best[2], it, False, f"diverged at iteration {it} (loss rising)"
        if value < config.loss_tolerance * config.scale**2:
            return best[1], best[2], it, True, f"loss below {config.loss_tolerance:g}"
        if abs(previous - value) < config.relative_tolerance * previous:
            return best[1], best[2], it, True, f"loss change below {config.relative_tolerance:g}"
        previous = value
        hess, grad = problem.normal_equations(rotations, translations)
        for _ in range(8):
            step = _solve_damped(hess, grad, damping, config.linear_solver).reshape(n_nodes, 6)
            if not np.isfinite(step).all():
                raise _nan_error(it)
            trial_r = _rotvec_matrices(step[:, :3]) @ rotations
            trial_t = translations + step[:, 3:]
            trial = problem.energy(trial_r, trial_t)
            if trial < value:
                rotations, translations = trial_r, trial_t
                damping = max(damping / 3.0, 1e-9)
                break
            damping *= 4.0
        else:  # no damping gives descent at these correspondences: a (local) minimum
            return best[1], best[2], it, True, "no descent step (local minimum)"
    problem.refresh(rotations, translations)
    value = problem.energy(rotations, translations)
    if math.isfinite(value) and value < best[0]:
        best = (value, rotations, translations)
    return best[1], best[2], config.iterations, False, "iteration budget used"



# ---------------------------------------------------------------------------------------------
# Baseline


def rigid_icp(
    prior: np.ndarray,
    observation: np.ndarray,
    *,
    max_distance: float = 0.02,
    iterations: int = 50,
) -> RegistrationResult:
    """Rigid point-to-point ICP (open3d) of ``prior (N, 3)`` onto ``observation (M, 3)``.

    ``max_distance``: correspondence cut-off in metres (0.02 m at the 0.12 m plant scale).
    Starts from the identity (the clouds share a frame). open3d does not report whether its
    criteria were met, so ``converged`` is always True and ``iterations`` is the budget; the
    result is low-confidence when its fitness (fraction of prior points with a correspondence
    within ``max_distance``) is below 0.3.
    """
    import open3d as o3d  # deferred: 0.7 s import

    prior = validate_points(prior, "prior")
    observation = validate_points(observation, "observation")
    if max_distance <= 0:
        raise ValueError(f"max_distance must be positive, got {max_distance}")
    start = time.perf_counter()
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(prior))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(observation))
    criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations)
    fit = o3d.pipelines.registration.registration_icp(
        src, dst, max_distance, np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPoint(), criteria,
    )
    transform = np.asarray(fit.transformation)
    warped = prior @ transform[:3, :3].T + transform[:3, 3]
    tree = Neighbours(observation)
    return RegistrationResult(
        warped=warped,
        chamfer_before=symmetric_chamfer(prior, observation, tree_b=tree),
        chamfer_after=symmetric_chamfer(warped, observation, tree_b=tree),
        iterations=iterations,
        seconds=time.perf_counter() - start,
        converged=True,
        low_confidence=bool(fit.fitness < 0.3),
        message=f"fitness {fit.fitness:.3f}, inlier rmse {fit.inlier_rmse:.4g} m",
        profile="rigid_icp",
    )


# ---------------------------------------------------------------------------------------------
# Choosing between the warp, the rigid alignment and the prior as it is

#: The candidates :func:`choose_alignment` compares, fewest degrees of freedom first.
ALIGNMENTS = ("none", "rigid", "warp")


def alignment_scores(observation: np.ndarray, candidates: dict[str, np.ndarray]) -> dict[str, float]:
    """How well each candidate cloud explains ``observation (M, 3)``: the mean distance from
    each observation point to the candidate's nearest point, metres.

    One-sided on purpose: the observation shows only part of the plant, so a candidate is not
    blamed for surface the observation never saw. No ground truth is needed.
    """
    observation = validate_points(observation, "observation")
    out = {}
    for name, cloud in candidates.items():
        cloud = validate_points(cloud, f"candidates[{name!r}]")
        out[name] = float(Neighbours(cloud).query(observation)[0].mean())
    return out


def choose_alignment(scores: dict[str, float], *, factor: float) -> str:
    """The candidate with the fewest degrees of freedom (order :data:`ALIGNMENTS`) whose score
    is at most ``factor`` times the best score.

    A warp always fits the observation at least as well as the prior it bends. Where the plant
    grew, the prior as it is lies several times farther from the observation than the warp;
    where it barely changed the two are close, and the warp's better fit of the observed part
    can come with unobserved parts moved the wrong way, so the simpler candidate is kept.
    """
    if not factor >= 1.0:
        raise ValueError(f"factor must be >= 1, got {factor!r}")
    unknown = sorted(set(scores) - set(ALIGNMENTS))
    if unknown or not scores:
        raise ValueError(f"scores must name some of {ALIGNMENTS}, got {sorted(scores)}")
    best = min(scores.values())
    return next(name for name in ALIGNMENTS if name in scores and scores[name] <= factor * best)


def select_alignment(result: RegistrationResult, prior: np.ndarray, observation: np.ndarray, *,
                     rigid: np.ndarray | None, factor: float) -> RegistrationResult:
    """``result`` (a warp of ``prior`` onto ``observation``), or the rigid alignment ``rigid``
    ``(N, 3)`` (None: not a candidate) or the unchanged prior where :func:`choose_alignment`
    prefers them; the returned result says which in ``alignment`` and carries the scores."""
    candidates = {"none": np.asarray(prior, dtype=np.float64), "warp": result.warped}
    if rigid is not None:
        candidates["rigid"] = np.asarray(rigid, dtype=np.float64)
    scores = alignment_scores(observation, candidates)
    choice = choose_alignment(scores, factor=factor)
    if choice == "warp":
        return dataclasses.replace(result, alignment="warp", alignment_scores=scores)
    warped = candidates[choice]
    word = "the prior as it is" if choice == "none" else "the rigid alignment"
    return dataclasses.replace(
        result, warped=warped, alignment=choice, alignment_scores=scores,
        chamfer_after=symmetric_chamfer(warped, observation),
        message=f"{result.message}; kept {word}: its mean distance to the observation is within "
                f"{factor:g} x the warp's ({1000 * scores[choice]:.3g} against "
                f"{1000 * scores['warp']:.3g} mm)",
    )
