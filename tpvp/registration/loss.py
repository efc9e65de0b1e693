"""The loss of eq. (2) on one prior/observation pair, and its hand-written gradient.

``L = l_arap L_arap + l_cd L_cd + l_lap L_lap`` over the node rotations ``omega_j`` (axis-angle)
and translations ``tau_j`` (in units of :attr:`EDLoss.t_unit` metres). :meth:`EDLoss.value` is
written in differentiable torch (autograd: the Adam driver, and the reference the tests compare
the fast path with); :meth:`EDLoss.value_and_grad` computes the same number and its gradient
with one forward and one hand-written reverse pass over sparse operators ('kdtree'
correspondences), several times cheaper than autograd on these small tensors.
"""

from __future__ import annotations

import copy
import warnings
from typing import NamedTuple

import numpy as np
import torch
from scipy import sparse

from tpvp.neighbours import Neighbours

from .config import RegistrationConfig
from .graph import DeformationGraph, anchor_matrix, warp_points
from .so3 import so3_exp, so3_exp_and_left_jacobian

__all__ = ["EDLoss", "Correspondences", "umbrella_laplacian", "torch_csr"]


class Correspondences(NamedTuple):
    """KD-tree nearest neighbours at one warp (int64 tensors)."""

    to_obs: torch.Tensor
    """``(P,)`` the observation point nearest each warped optimisation point."""
    obs_index: torch.Tensor
    """``(M,)`` the observation samples of the observation-to-prior direction."""
    to_prior: torch.Tensor
    """``(M,)`` the warped optimisation point nearest each observation sample."""


class _Targets(NamedTuple):
    """Per-refresh constants of the hand-written gradient."""

    matched: torch.Tensor  # (P, 3) obs[to_obs]
    sampled: torch.Tensor  # (M, 3) obs[obs_index]
    pick: torch.Tensor  # (M x P) CSR selecting obs-nearest prior points
    pick_t: torch.Tensor  # its transpose (P x M)


class _Operators(NamedTuple):
    """CSR operators of the hand-written gradient (float32 torch)."""

    blend: torch.Tensor  # (P x J) anchor weights
    blend_t: torch.Tensor
    lap: torch.Tensor | None  # (P x P) umbrella Laplacian, None without neighbours
    lap_t: torch.Tensor | None
    diff: torch.Tensor | None  # (J k x J) node translations -> ARAP edge differences, None without edges
    diff_t: torch.Tensor | None


class EDLoss:
    """Eq. (2) for ``points (P, 3)`` (the optimisation points of the prior) against
    ``observation (M, 3)`` on ``graph``, as float32 tensors on ``device``.

    ``rng`` draws the Chamfer samples. Call :meth:`refresh` before each outer iteration in
    'kdtree' mode; it fixes the correspondences the loss uses until the next refresh.
    """

    def __init__(self, points: np.ndarray, observation: np.ndarray, graph: DeformationGraph,
                 config: RegistrationConfig, device: torch.device, rng: np.random.Generator):
        self.device = device
        self.points = self._tensor(points)
        self.obs = self._tensor(observation)
        self.rng = rng
        # Laplacian neighbourhoods on the undeformed (sub)sampled prior: first-order umbrella
        lk = min(config.loss.laplacian_k, len(points) - 1)
        if lk >= 1:
            _, nb = Neighbours(points).query(points, k=lk + 1)
            self.lap_nb = self._tensor(nb[:, 1:].reshape(len(points), lk), torch.int64)
            self.lap_rest = self._laplacian(self.points)
        else:
            self.lap_nb = None
        self.obs_tree = Neighbours(observation)
        self.obs_np = observation
        self.lap_ops = (None, None)
        if self.lap_nb is not None and config.loss.correspondences == "kdtree":
            lap = umbrella_laplacian(self.lap_nb.cpu().numpy())
            self.lap_ops = (torch_csr(lap, device), torch_csr(lap.T.tocsr(), device))
        self._use_graph(graph, config)

    def _tensor(self, array, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(array, dtype=dtype, device=self.device)

    def _use_graph(self, graph: DeformationGraph, config: RegistrationConfig) -> None:
        """The graph-dependent state: nodes, anchors, edges, units, the sparse operators."""
        self.config = config
        self.nodes = self._tensor(graph.nodes)
        self.anchor_index = self._tensor(graph.anchor_index, torch.int64)
        self.anchor_weight = self._tensor(graph.anchor_weight)
        self.edges = self._tensor(graph.edges, torch.int64)
        self.edge_weights = self._tensor(graph.edge_weights)
        self.edge_offsets = self.nodes[self.edges] - self.nodes[:, None, :]  # (J, k, 3)
        # lbfgs works in node-voxel units of translation, which balances it against radians; adam
        # in metres at plant scale 1 (so its step follows the plant)
        lbfgs = config.optimiser.method == "lbfgs"
        self.t_unit = config.length(config.graph.node_voxel) if lbfgs else config.scale
        self.loss_unit = self.t_unit**2
        self.pairs: Correspondences | None = None
        self.ops: _Operators | None = None
        self.targets: _Targets | None = None
        if config.loss.correspondences == "kdtree":
            self.ops = self._operators()

    def on_graph(self, graph: DeformationGraph, config: RegistrationConfig) -> "EDLoss":
        """The same points, observation and Laplacian on another graph (the coarse stage)."""
        other = copy.copy(self)
        other._use_graph(graph, config)
        return other

    def _laplacian(self, x: torch.Tensor) -> torch.Tensor:
        return x - x[self.lap_nb].mean(1)

    def transforms(self, omega: torch.Tensor, tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Node rotations ``(J, 3, 3)`` and translations ``(J, 3)`` in metres."""
        return so3_exp(omega), tau * self.t_unit

    def warp(self, rotations: torch.Tensor, translations: torch.Tensor, index=None) -> torch.Tensor:
        """Eq. (1) at the optimisation points (or those at ``index``), differentiable."""
        pts = self.points if index is None else self.points[index]
        ai = self.anchor_index if index is None else self.anchor_index[index]
        aw = self.anchor_weight if index is None else self.anchor_weight[index]
        return warp_points(pts, self.nodes, ai, aw, rotations, translations)

    def arap(self, rotations: torch.Tensor, translations: torch.Tensor) -> torch.Tensor:
        """ED regulariser: sum_k w_jk |R_j (n_k - n_j) + n_j + t_j - (n_k + t_k)|^2, mean over j."""
        if self.edges.shape[1] == 0:
            return rotations.new_zeros(())
        # R_j (n_k - n_j) + t_j - t_k - (n_k - n_j), with the offsets precomputed
        rotated = (rotations[:, None, :, :] * self.edge_offsets[:, :, None, :]).sum(-1)
        moved = translations.index_select(0, self.edges.reshape(-1)).view(*self.edges.shape, 3)
        residual = rotated - self.edge_offsets + translations[:, None, :] - moved
        return (self.edge_weights * (residual**2).sum(-1)).sum(1).mean()

    def laplacian(self, rotations: torch.Tensor, translations: torch.Tensor, warped=None) -> torch.Tensor:
        """Change of the umbrella Laplacian, mean |L(P~)_i - L(P)_i|^2 (zero for a rigid move).

        With ``warped`` (all optimisation points) it is exact; otherwise it is sampled on
        ``chamfer_samples`` points, warping only them and their neighbours.
        """
        if self.lap_nb is None:
            return rotations.new_zeros(())
        if warped is not None:
            return ((self._laplacian(warped) - self.lap_rest) ** 2).sum(-1).mean()
        n = min(self.config.loss.chamfer_samples, len(self.points))
        idx = torch.as_tensor(self.rng.choice(len(self.points), n, replace=False), device=self.device)
        nb = self.lap_nb[idx]
        centre = self.warp(rotations, translations, idx)
        around = self.warp(rotations, translations, nb.reshape(-1)).reshape(*nb.shape, 3)
        lap = centre - around.mean(1)
        return ((lap - self.lap_rest[idx]) ** 2).sum(-1).mean()

    def refresh(self, omega: torch.Tensor, tau: torch.Tensor) -> None:
        """Fix KD-tree correspondences at the current warp (the 'kdtree' mode)."""
        with torch.no_grad():
            rotations, translations = self.transforms(omega, tau)
            warped = self._warp_csr(rotations, translations) if self.ops is not None else self.warp(
                rotations, translations)
            warped = warped.cpu().numpy().astype(np.float64)
        n_obs = min(self.config.loss.chamfer_samples, len(self.obs_np))
        obs_idx = self.rng.choice(len(self.obs_np), n_obs, replace=False)
        to_obs = self.obs_tree.query(warped)[1]
        to_prior = Neighbours(warped).query(self.obs_np[obs_idx])[1]
        as_index = lambda a: torch.as_tensor(a, dtype=torch.int64, device=self.device)  # noqa: E731
        self.pairs = Correspondences(as_index(to_obs), as_index(obs_idx), as_index(to_prior))
        if self.ops is not None:
            self._set_targets(to_obs, obs_idx, to_prior)

    def chamfer(self, rotations: torch.Tensor, translations: torch.Tensor):
        """Symmetric Chamfer L_cd of mean squared NN distances (sum of both directions), m^2.

        Returns ``(value, warped)``; ``warped`` is the full warped point set when it was
        computed on the way (kdtree mode), else None.
        """
        if self.config.loss.correspondences == "kdtree":
            warped = self.warp(rotations, translations)
            pairs = self.pairs
            a = ((warped - self.obs[pairs.to_obs]) ** 2).sum(-1).mean()
            b = ((self.obs[pairs.obs_index] - warped[pairs.to_prior]) ** 2).sum(-1).mean()
            return a + b, warped
        n = self.config.loss.chamfer_samples
        pick = lambda size: torch.as_tensor(  # noqa: E731
            self.rng.choice(size, min(n, size), replace=False), device=self.device
        )
        warped_s = self.warp(rotations, translations, pick(len(self.points)))
        d2 = torch.cdist(warped_s, self.obs[pick(len(self.obs_np))]) ** 2
        return d2.min(1).values.mean() + d2.min(0).values.mean(), None

    def value(self, omega: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """Eq. (2) in m^2, differentiable by autograd (the reference of :meth:`value_and_grad`)."""
        loss = self.config.loss
        rotations, translations = self.transforms(omega, tau)
        cd, warped = self.chamfer(rotations, translations)
        total = loss.w_arap * self.arap(rotations, translations) + loss.w_chamfer * cd
        if loss.w_laplacian > 0:
            with torch.set_grad_enabled(loss.laplacian_acts and torch.is_grad_enabled()):
                # released behaviour (laplacian_acts=False): the value counts, no gradient
                lap = self.laplacian(rotations, translations, warped)
            total = total + loss.w_laplacian * lap
        return total

    def _operators(self) -> _Operators:
        """Sparse (CSR) operators of the hand-written gradient, built once per graph.

        ``blend (P x J)`` holds the anchor weights, so ``blend @ table`` is eq. (1)'s blend of
        the per-node ``(J, 12)`` table and ``blend^T @ g`` pulls a per-point gradient back;
        ``lap (P x P)``, the umbrella Laplacian ``I - mean over neighbours``, does not depend on
        the graph (built once in ``__init__``); ``diff (J k x J)`` maps node translations to the
        ARAP edge differences ``t_j - t_m``. CSR products are an order of magnitude cheaper than
        ``index_add_`` / gathers on CPU and run the same on CUDA.
        """
        n_nodes = len(self.nodes)
        blend = anchor_matrix(self.anchor_index.cpu().numpy(), self.anchor_weight.cpu().numpy(), n_nodes)
        edges = self.edges.cpu().numpy()
        diff = diff_t = None
        if edges.shape[1]:
            rows = np.arange(edges.size)
            diff = sparse.csr_matrix(
                (np.concatenate([np.ones(edges.size), -np.ones(edges.size)]),
                 (np.concatenate([rows, rows]), np.concatenate([np.repeat(np.arange(n_nodes), edges.shape[1]),
                                                                edges.ravel()]))),
                shape=(edges.size, n_nodes))
            diff, diff_t = torch_csr(diff, self.device), torch_csr(diff.T.tocsr(), self.device)
        return _Operators(torch_csr(blend, self.device), torch_csr(blend.T.tocsr(), self.device),
                          *self.lap_ops, diff, diff_t)

    def _set_targets(self, to_obs: np.ndarray, obs_idx: np.ndarray, to_prior: np.ndarray) -> None:
        """Matched observation points and the ``(M x P)`` selection of the prior points nearest
        to the observation samples, for the hand-written gradient."""
        n_pts, n_obs = len(self.points), len(to_prior)
        order = np.argsort(to_prior, kind="stable")
        starts = np.concatenate([[0], np.cumsum(np.bincount(to_prior, minlength=n_pts))])
        ones = np.ones(n_obs)
        self.targets = _Targets(
            self.obs[torch.as_tensor(to_obs, device=self.device)],
            self.obs[torch.as_tensor(obs_idx, device=self.device)],
            torch_csr((np.arange(n_obs + 1), to_prior, ones), (n_obs, n_pts), self.device),
            torch_csr((starts, order, ones), (n_pts, n_obs), self.device),
        )

    def _warp_csr(self, rotations: torch.Tensor, translations: torch.Tensor) -> torch.Tensor:
        """Eq. (1) for the optimisation points through the ``(J, 12)`` table
        ``[R_j, n_j + t_j - R_j n_j]`` and the CSR anchor-weight matrix."""
        offsets = self.nodes + translations - torch.bmm(rotations, self.nodes[:, :, None])[..., 0]
        blend = self.ops.blend @ torch.cat([rotations.reshape(-1, 9), offsets], 1)
        return torch.bmm(blend[:, :9].view(-1, 3, 3), self.points[:, :, None])[..., 0] + blend[:, 9:]

    def value_and_grad(self, omega: torch.Tensor, tau: torch.Tensor):
        """Eq. (2) in m^2 and its gradient ``(d/d omega, d/d tau)``, without autograd.

        'kdtree' correspondences only. One forward pass and one hand-written reverse pass:
        the per-point gradient ``G = dL/dp~`` (Chamfer both ways, Laplacian through ``L^T``)
        is pulled back through eq. (1) to the ``(J, 12)`` table of blended rotations and
        offsets by one sparse product, the ARAP term adds its own, and the rotation part
        reaches the axis-angle through the left Jacobian of SO(3):
        ``dL/d omega = J_l(omega)^T vee(G_R R^T)`` with ``vee(M) = (M21 - M12, M02 - M20,
        M10 - M01)``. The same numbers as :meth:`value` with ``backward()`` (tested).
        """
        if self.ops is None:
            raise ValueError("value_and_grad needs config.loss.correspondences 'kdtree'")
        loss, ops = self.config.loss, self.ops
        rotations, left_jac = so3_exp_and_left_jacobian(omega)
        translations = tau * self.t_unit
        pts, nodes = self.points, self.nodes
        n_pts, n_nodes = len(pts), len(nodes)
        warped = self._warp_csr(rotations, translations)
        # Chamfer, both directions, and its gradient on the warped points
        targets = self.targets
        diff_a = warped - targets.matched
        diff_b = targets.pick @ warped - targets.sampled
        n_obs = len(targets.sampled)
        cd_a = (diff_a * diff_a).sum() / n_pts
        grad = diff_a * (2.0 * loss.w_chamfer / n_pts)
        cd_b = (diff_b * diff_b).sum() / n_obs
        grad = grad + targets.pick_t @ (diff_b * (2.0 * loss.w_chamfer / n_obs))
        total = loss.w_chamfer * (cd_a + cd_b)
        if loss.w_laplacian > 0 and self.lap_nb is not None:
            dev = ops.lap @ warped - self.lap_rest
            total = total + loss.w_laplacian * (dev * dev).sum() / n_pts
            if loss.laplacian_acts:
                grad = grad + ops.lap_t @ (dev * (2.0 * loss.w_laplacian / n_pts))
        # pull back through eq. (1) to the table
        per_point = torch.cat([torch.bmm(grad[:, :, None], pts[:, None, :]).reshape(-1, 9), grad], 1)
        g_table = ops.blend_t @ per_point
        g_trans = g_table[:, 9:]
        g_rot = g_table[:, :9].view(-1, 3, 3) - torch.bmm(g_trans[:, :, None], nodes[:, None, :])
        if loss.w_arap > 0 and ops.diff is not None:
            k = self.edges.shape[1]
            rotated = torch.bmm(self.edge_offsets, rotations.transpose(1, 2))  # R_j e_jk, (J, k, 3)
            residual = rotated - self.edge_offsets + (ops.diff @ translations).view(n_nodes, k, 3)
            total = total + loss.w_arap * (self.edge_weights * (residual * residual).sum(-1)).sum() / n_nodes
            q = residual * (self.edge_weights[..., None] * (2.0 * loss.w_arap / n_nodes))
            g_rot = g_rot + torch.bmm(q.transpose(1, 2), self.edge_offsets)
            g_trans = g_trans + ops.diff_t @ q.reshape(-1, 3)
        m = torch.bmm(g_rot, rotations.transpose(1, 2))
        vee = torch.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1)
        g_omega = torch.bmm(left_jac.transpose(1, 2), vee[:, :, None])[..., 0]  # J_l^T vee
        return total, g_omega, g_trans * self.t_unit


def umbrella_laplacian(neighbours: np.ndarray) -> sparse.csr_matrix:
    """``L = I - mean over neighbours`` as a ``(P, P)`` CSR matrix; ``neighbours (P, k)``."""
    n, k = neighbours.shape
    mean = sparse.csr_matrix(
        (np.full(neighbours.size, 1.0 / k), neighbours.ravel(), np.arange(0, neighbours.size + 1, k)), shape=(n, n))
    return (sparse.identity(n, format="csr") - mean).tocsr()


def torch_csr(matrix, shape_or_device, device=None) -> torch.Tensor:
    """A float32 torch CSR tensor with int32 indices (the fast path of CPU sparse products).

    ``torch_csr(scipy_csr, device)`` or ``torch_csr((indptr, indices, data), shape, device)``.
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
