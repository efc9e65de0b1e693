"""Rigid point-to-point ICP, the rigid-prior baseline (open3d)."""

from __future__ import annotations

import time

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.neighbours import Neighbours, symmetric_chamfer

from .result import RegistrationResult

__all__ = ["rigid_icp"]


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
