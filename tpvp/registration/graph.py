"""The deformation graph of eq. (1): nodes, node edges, point anchors and the warp itself."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy import sparse

from tpvp.neighbours import Neighbours

from .config import RegistrationConfig

__all__ = ["DeformationGraph", "voxel_nodes", "anchor_weights", "build_graph", "graph_on_nodes",
           "warp_points", "apply_warp", "blend_warp", "anchor_matrix"]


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


def anchor_weights(points: np.ndarray, nodes: np.ndarray, k: int, sigma: float,
                   tree: Neighbours | None = None) -> tuple[np.ndarray, np.ndarray]:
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
    """ED graph of ``prior (N, 3)`` with anchors for ``points (P, 3)`` (a subset of it), with the
    lengths of ``config.graph`` at ``config.scale``."""
    graph = config.graph
    return graph_on_nodes(voxel_nodes(prior, config.length(graph.node_voxel)), points,
                          graph_k=graph.graph_k, anchors=graph.anchors, sigma=config.length(graph.anchor_sigma))


def graph_on_nodes(nodes: np.ndarray, points: np.ndarray, *, graph_k: int, anchors: int,
                   sigma: float) -> DeformationGraph:
    """The ED graph on given ``nodes (J, 3)``: ``graph_k``-NN edges with 1/d weights, ``anchors``
    Gaussian anchors (kernel ``sigma``, metres) for ``points (P, 3)``."""
    tree = Neighbours(nodes)
    k = min(graph_k, len(nodes) - 1)
    if k >= 1:
        dist, edges = tree.query(nodes, k=k + 1)
        dist, edges = dist[:, 1:].reshape(len(nodes), k), edges[:, 1:].reshape(len(nodes), k)
        inv = 1.0 / np.maximum(dist, 1e-12)
        edge_weights = inv / inv.sum(axis=1, keepdims=True)
    else:  # a single node has no edges
        edges = np.zeros((len(nodes), 0), dtype=np.int64)
        edge_weights = np.zeros((len(nodes), 0))
    index, weight = anchor_weights(points, nodes, anchors, sigma, tree)
    return DeformationGraph(nodes, edges.astype(np.int64), edge_weights, index, weight)


def warp_points(points: torch.Tensor, nodes: torch.Tensor, index: torch.Tensor, weight: torch.Tensor,
                rotations: torch.Tensor, translations: torch.Tensor) -> torch.Tensor:
    """Eq. (1) in torch for ``points (P, 3)`` with anchors ``index/weight (P, K)``, node
    ``rotations (J, 3, 3)`` and ``translations (J, 3)``; returns ``(P, 3)``.

    Written as ``p~ = (sum_k w_k R_k) p + sum_k w_k c_k`` with ``c_k = n_k + t_k - R_k n_k``,
    so one gather of a ``(J, 12)`` table serves the whole warp (one cheap backward).
    """
    offsets = nodes + translations - (rotations * nodes[:, None, :]).sum(-1)
    table = torch.cat([rotations.reshape(-1, 9), offsets], 1)
    gathered = table.index_select(0, index.reshape(-1)).view(*index.shape, 12)
    blend = (weight[..., None] * gathered).sum(1)
    linear = blend[:, :9].view(-1, 3, 3)
    return (linear * points[:, None, :]).sum(-1) + blend[:, 9:]


def apply_warp(points: np.ndarray, nodes: np.ndarray, rotations: np.ndarray, translations: np.ndarray, *,
               anchors: int, sigma: float) -> np.ndarray:
    """Warp ``points (N, 3)`` by eq. (1) with node ``rotations (J, 3, 3)``, ``translations (J, 3)``.

    float64 numpy, metres. Eq. (1) is rewritten as ``p~ = (sum_j w_ij R_j) p + sum_j w_ij c_j``
    with ``c_j = n_j + t_j - R_j n_j``, and both blends are one sparse product with the
    ``(N, J)`` anchor-weight matrix, which avoids gathering ``(N, K_a, 3, 3)`` arrays.
    """
    return blend_warp(points, nodes, rotations, translations, anchors=anchors, sigma=sigma)[1]


def blend_warp(points: np.ndarray, nodes: np.ndarray, rotations: np.ndarray, translations: np.ndarray, *,
               anchors: int, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) at ``points``: ``(linear (N, 3, 3) = sum_j w_ij R_j, warped points (N, 3))``."""
    index, weight = anchor_weights(points, nodes, anchors, sigma)
    blend = anchor_matrix(index, weight, len(nodes))
    offsets = nodes + translations - np.einsum("jab,jb->ja", rotations, nodes)
    per_point = blend @ np.concatenate([rotations.reshape(-1, 9), offsets], axis=1)
    linear = per_point[:, :9].reshape(-1, 3, 3)
    return linear, np.einsum("pab,pb->pa", linear, points) + per_point[:, 9:]


def anchor_matrix(index: np.ndarray, weight: np.ndarray, n_nodes: int) -> sparse.csr_matrix:
    """The ``(P, J)`` CSR matrix of anchor weights: row ``i`` holds ``weight[i]`` at ``index[i]``."""
    k = index.shape[1]
    return sparse.csr_matrix(
        (np.asarray(weight, dtype=np.float64).ravel(), index.ravel(), np.arange(0, k * len(index) + 1, k)),
        shape=(len(index), n_nodes),
    )
