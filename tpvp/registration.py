"""Non-rigid registration of the previous cycle's model onto this cycle's partial scan.

Embedded deformation (ED, Sumner et al. 2007) as in the paper's Sec. III-A: graph nodes
``n_j`` come from voxel down-sampling the prior ``P``; each prior point ``p_i`` is attached to
its ``K_a`` nearest nodes with normalised Gaussian weights ``w_ij``; every node carries a
rotation ``R_j = exp([omega_j]_x)`` (axis-angle, exponential map) and a translation ``t_j``;
the warp is

    p~_i = sum_j w_ij (R_j (p_i - n_j) + n_j + t_j)                                    (1)

and the loss ``L = l_arap L_arap + l_cd L_cd + l_lap L_lap`` (2) with weights 1.0 / 0.1 / 0.01.

Two named profiles (:data:`PROFILES`):

* ``released`` reproduces the authors' released code (REFERENCE section 2): Adam, learning
  rate 0.001 with 0.999 decay, 300 steps, early stop below 1e-7, ``K_a = 4``, 8-NN node graph
  with 1/d weights, anchor sigma 1.5 x 0.004 m, Chamfer on 1000 random points of each cloud per
  step, and a Laplacian term that is evaluated without gradient (so it never acts).
* ``default`` is the same model solved quickly: the prior is represented by a fixed
  subsample during the optimisation (the warp is applied to all points once at the end),
  Chamfer correspondences come from KD-trees refreshed every outer step, and each outer step
  runs a few L-BFGS iterations on the resulting least-squares problem. Its Laplacian term acts
  (with gradient). See ``docs/registration.md`` for the measurements behind the choice.
* ``gauss_newton`` solves the same least-squares energy by Levenberg-Marquardt with an analytic
  sparse Jacobian (numpy / scipy.sparse, CPU only): one damped Gauss-Newton step per KD-tree
  refresh. Measured less accurate than ``default`` on the tomato pairs at a similar CPU time,
  so it is an option, not the default.

All lengths are metres; the defaults assume a plant normalised to about 0.12 m (see
``RegistrationConfig.scale`` for other sizes).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from scipy import sparse
from scipy.spatial import cKDTree

from tpvp.data.readers import validate_points
from tpvp.errors import RegistrationError

__all__ = [
    "RegistrationConfig",
    "RegistrationResult",
    "PROFILES",
    "get_profile",
    "register",
    "rigid_icp",
    "so3_exp",
    "DeformationGraph",
    "build_graph",
]


class RegistrationConfig(BaseModel):
    """Settings of the embedded-deformation registration (paper Sec. III-A, REFERENCE 2).

    Every length is multiplied by ``scale`` (see :meth:`length`), so a plant ``s`` times larger
    than the 0.12 m reference only needs ``scale = s``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field("custom", description="Profile name reported in the result.")
    scale: float = Field(
        1.0, gt=0, description="Multiplies every length below (node_voxel, anchor_sigma, "
        "overlap_distance, no_overlap_margin); 1.0 for a plant of about 0.12 m radius."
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
    iterations: int = Field(300, ge=1, description="Adam steps, or outer L-BFGS iterations.")
    inner_iterations: int = Field(5, ge=1, description="L-BFGS steps per outer iteration.")
    learning_rate: float = Field(0.001, gt=0, description="Adam learning rate (released 0.001).")
    lr_decay: float = Field(0.999, gt=0, le=1, description="Exponential decay per Adam step.")
    loss_tolerance: float = Field(1e-7, ge=0, description="Stop when the loss falls below this.")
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
        iterations=25,
        inner_iterations=6,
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
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*omega.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(k)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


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


def anchor_weights(points: np.ndarray, nodes: np.ndarray, k: int, sigma: float, tree=None):
    """The ``k`` nearest nodes of each point and their normalised Gaussian weights.

    Returns ``(index (P, k) int64, weight (P, k) float64)``; rows of ``weight`` sum to one.
    """
    k = min(k, len(nodes))
    tree = cKDTree(nodes) if tree is None else tree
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
    nodes = voxel_nodes(prior, config.length(config.node_voxel))
    tree = cKDTree(nodes)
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
    index, weight = anchor_weights(points, nodes, anchors, sigma)
    k = index.shape[1]
    blend = sparse.csr_matrix(
        (weight.ravel(), index.ravel(), np.arange(0, k * len(points) + 1, k)),
        shape=(len(points), len(nodes)),
    )
    offsets = nodes + translations - np.einsum("jab,jb->ja", rotations, nodes)
    per_point = blend @ np.concatenate([rotations.reshape(-1, 9), offsets], axis=1)
    linear = per_point[:, :9].reshape(-1, 3, 3)
    return np.einsum("pab,pb->pa", linear, points) + per_point[:, 9:]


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
        self.obs_tree = cKDTree(observation)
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
            nb = cKDTree(points).query(points, k=lk + 1)[1][:, 1:].reshape(n_pts, lk)
            lap = sparse.identity(n_pts, format="csr") - sparse.csr_matrix(
                (np.full(nb.size, 1.0 / lk), nb.ravel(), np.arange(0, nb.size + 1, lk)), shape=(n_pts, n_pts))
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
        to_obs = self.obs_tree.query(warped, k=1)[1]
        to_prior = cKDTree(warped).query(self.obs[obs_idx], k=1)[1]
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


def _chamfer(a: np.ndarray, b: np.ndarray, tree_b: cKDTree | None = None, tree_a: cKDTree | None = None) -> float:
    """Symmetric Chamfer: mean of the two mean nearest-neighbour distances, metres."""
    tree_b = cKDTree(b) if tree_b is None else tree_b
    tree_a = cKDTree(a) if tree_a is None else tree_a
    ab = tree_b.query(a, k=1)[0].mean()
    ba = tree_a.query(b, k=1)[0].mean()
    return float(0.5 * (ab + ba))


class _Problem:
    """The ED loss of one prior/observation pair on one device (float32 tensors)."""

    def __init__(self, prior_sub, observation, graph, config, device, rng):
        self.config = config
        self.device = device
        as_t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=device)  # noqa: E731
        self.points = as_t(prior_sub)
        self.obs = as_t(observation)
        self.nodes = as_t(graph.nodes)
        self.anchor_index = as_t(graph.anchor_index, torch.int64)
        self.anchor_weight = as_t(graph.anchor_weight)
        self.edges = as_t(graph.edges, torch.int64)
        self.edge_weights = as_t(graph.edge_weights)
        self.edge_offsets = self.nodes[self.edges] - self.nodes[:, None, :]  # (J, k, 3)
        self.rng = rng
        # Laplacian neighbourhoods on the undeformed (sub)sampled prior: first-order umbrella
        lk = min(config.laplacian_k, len(prior_sub) - 1)
        if lk >= 1:
            _, nb = cKDTree(prior_sub).query(prior_sub, k=lk + 1)
            self.lap_nb = as_t(nb[:, 1:].reshape(len(prior_sub), lk), torch.int64)
            self.lap_rest = self._laplacian(self.points)
        else:
            self.lap_nb = None
        self.obs_tree = cKDTree(observation)
        self.obs_np = observation
        # lbfgs works in node-voxel units of translation, which balances it against radians
        self.t_unit = config.length(config.node_voxel) if config.optimizer == "lbfgs" else 1.0
        self.loss_unit = self.t_unit**2
        self.pairs = None
        self.trim = None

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
            warped = self.warp(*self.transforms(omega, tau)).cpu().numpy().astype(np.float64)
        n_obs = min(self.config.chamfer_samples, len(self.obs_np))
        obs_idx = self.rng.choice(len(self.obs_np), n_obs, replace=False)
        to_obs = self.obs_tree.query(warped, k=1)[1]
        to_prior = cKDTree(warped).query(self.obs_np[obs_idx], k=1)[1]
        dev = self.device
        if self.config.chamfer_trim is not None:
            dist = np.linalg.norm(warped - self.obs_np[to_obs], axis=1)
            self.trim = torch.as_tensor(dist <= self.config.length(self.config.chamfer_trim), dtype=torch.float32, device=dev)
        self.pairs = (
            torch.as_tensor(to_obs, dtype=torch.int64, device=dev),
            torch.as_tensor(obs_idx, dtype=torch.int64, device=dev),
            torch.as_tensor(to_prior, dtype=torch.int64, device=dev),
        )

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


def _check_overlap(nodes: np.ndarray, observation: np.ndarray, margin: float) -> None:
    """RegistrationError when no observation point is within ``margin`` of a graph node."""
    nearest = cKDTree(nodes).query(observation, k=1, distance_upper_bound=margin)[0]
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
    if config.optimizer == "gauss_newton":
        if config.correspondences != "kdtree":
            raise ValueError("config.correspondences must be 'kdtree' with optimizer 'gauss_newton'")
        lsq = _LeastSquares(sub, observation, graph, config, rng)
        rotations, translations, iterations, converged, message = _run_gauss_newton(lsq)
    else:
        problem = _Problem(sub, observation, graph, config, device, rng)
        omega = torch.zeros((len(graph.nodes), 3), dtype=torch.float32, device=device, requires_grad=True)
        tau = torch.zeros_like(omega, requires_grad=True)

        # 2. optimise the node transforms
        run = _run_adam if config.optimizer == "adam" else _run_lbfgs
        omega_best, tau_best, iterations, converged, message = run(problem, omega, tau)
        rotations = so3_exp(omega_best.double()).cpu().numpy()
        translations = (tau_best.double() * problem.t_unit).cpu().numpy()

    # 3. warp every prior point once with the best node transforms (float64)
    warped = apply_warp(
        prior, graph.nodes, rotations, translations,
        anchors=config.anchors, sigma=config.length(config.anchor_sigma),
    )

    # 4. quality figures on at most `metric_points` points of each cloud
    metric_rng = np.random.default_rng(config.seed + 1)
    keep = _subsample(np.arange(len(prior)), config.metric_points, metric_rng)
    obs_m = _subsample(observation, config.metric_points, metric_rng)
    obs_tree = cKDTree(obs_m)
    before = _chamfer(prior[keep], obs_m, obs_tree)
    after_tree = cKDTree(warped[keep])
    after = _chamfer(warped[keep], obs_m, obs_tree, after_tree)
    near = after_tree.query(obs_m, k=1)[0] < config.length(config.overlap_distance)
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
        if value < config.loss_tolerance:
            return best[1], best[2], it, True, f"loss below {config.loss_tolerance:g}"
        loss.backward()
        opt.step()
        sched.step()
    return best[1], best[2], config.iterations, False, "iteration budget used"


def _run_lbfgs(problem: _Problem, omega, tau):
    config = problem.config
    opt = torch.optim.LBFGS(
        [omega, tau], lr=1.0, max_iter=config.inner_iterations, history_size=10,
        line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-12,
    )
    previous = math.inf
    best = (math.inf, omega.detach().clone(), tau.detach().clone())

    def closure():
        opt.zero_grad()
        loss = problem.loss(omega, tau) / problem.loss_unit
        loss.backward()
        return loss

    for it in range(1, config.iterations + 1):
        problem.refresh(omega, tau)
        opt.state.clear()  # the correspondences changed: a fresh curvature history
        with torch.no_grad():
            start_value = float(problem.loss(omega, tau)) / problem.loss_unit
        if not math.isfinite(start_value):
            raise _nan_error(it)
        if start_value < best[0]:
            best = (start_value, omega.detach().clone(), tau.detach().clone())
        elif start_value > config.divergence_factor * best[0]:
            return best[1], best[2], it, False, f"diverged at iteration {it} (loss rising)"
        if start_value * problem.loss_unit < config.loss_tolerance:
            return best[1], best[2], it, True, f"loss below {config.loss_tolerance:g}"
        if abs(previous - start_value) < config.relative_tolerance * previous:
            return best[1], best[2], it, True, f"loss change below {config.relative_tolerance:g}"
        previous = start_value
        opt.step(closure)
        if not (torch.isfinite(omega).all() and torch.isfinite(tau).all()):
            raise _nan_error(it)
    # score the last step's parameters at fresh correspondences
    problem.refresh(omega, tau)
    with torch.no_grad():
        value = float(problem.loss(omega, tau)) / problem.loss_unit
    if math.isfinite(value) and value < best[0]:
        best = (value, omega.detach().clone(), tau.detach().clone())
    return best[1], best[2], config.iterations, False, "iteration budget used"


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
        if value < config.loss_tolerance:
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
    tree = cKDTree(observation)
    return RegistrationResult(
        warped=warped,
        chamfer_before=_chamfer(prior, observation, tree),
        chamfer_after=_chamfer(warped, observation, tree),
        iterations=iterations,
        seconds=time.perf_counter() - start,
        converged=True,
        low_confidence=bool(fit.fitness < 0.3),
        message=f"fitness {fit.fitness:.3f}, inlier rmse {fit.inlier_rmse:.4g} m",
        profile="rigid_icp",
    )
