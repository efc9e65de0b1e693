"""Rotations of the graph nodes: the SO(3) exponential map and its left Jacobian (torch, batched)."""

from __future__ import annotations

import torch

__all__ = ["so3_exp", "so3_left_jacobian", "so3_exp_and_left_jacobian", "skew"]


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
    k = skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(k)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_left_jacobian(omega: torch.Tensor) -> torch.Tensor:
    """Left Jacobian of SO(3), batched: ``(..., 3)`` -> ``(..., 3, 3)``.

    ``exp(omega + d) = exp([J_l d]_x) exp(omega)`` to first order in ``d``;
    ``J_l = I + B [w]_x + C [w]_x^2`` with ``B = (1 - cos t)/t^2``, ``C = (t - sin t)/t^3``
    (Taylor series below ``t = 1e-3``).
    """
    return so3_exp_and_left_jacobian(omega)[1]


def so3_exp_and_left_jacobian(omega: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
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
    flat_skew = skew(omega).reshape(*batch, 9)
    outer = (omega[..., :, None] * omega[..., None, :]).reshape(*batch, 9)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).reshape(9)
    rotation = eye * (1 - b * theta2) + a * flat_skew + b * outer
    left = eye * (1 - c * theta2) + b * flat_skew + c * outer
    return rotation.view(*batch, 3, 3), left.view(*batch, 3, 3)


def skew(omega: torch.Tensor) -> torch.Tensor:
    """``[w]_x`` for ``omega (..., 3)``, shape ``(..., 3, 3)``."""
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*omega.shape[:-1], 3, 3)
