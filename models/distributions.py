"""Closed-form pieces of the MRSSM: Gaussian product of experts, Gaussian KL, quaternions.

All Gaussians are diagonal, given by ``(mean, std)`` tensors of the same shape ``(..., D)``.
Quaternions are ``(w, x, y, z)`` in the last dimension (the dataset's convention).
"""

from __future__ import annotations

import torch

from forestdata.schema import DT


def product_of_experts(
    means: torch.Tensor, stds: torch.Tensor, mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fuse ``E`` diagonal Gaussian experts into one Gaussian (Hinton 2002; Wu & Goodman 2018).

    ``means``, ``stds``: ``(E, ..., D)``; ``mask``: ``(E, ...)`` bool, false for an absent
    expert, which then contributes nothing. Precision ``P = sum_i m_i / s_i^2``, mean
    ``(sum_i m_i mu_i / s_i^2) / P``. At least one expert must be present everywhere (the
    MRSSM's prior expert always is).
    """
    precision = stds.pow(-2)  # (E, ..., D)
    if mask is not None:
        precision = precision * mask.unsqueeze(-1).to(precision.dtype)
    total = precision.sum(0)  # (..., D)
    mean = (precision * means).sum(0) / total
    return mean, total.rsqrt()


def kl_gaussian(
    mean_q: torch.Tensor, std_q: torch.Tensor, mean_p: torch.Tensor, std_p: torch.Tensor
) -> torch.Tensor:
    """``KL(N(mean_q, std_q) || N(mean_p, std_p))`` summed over the last dimension, nats."""
    var_ratio = (std_q / std_p).pow(2)
    t = ((mean_q - mean_p) / std_p).pow(2)
    return 0.5 * (var_ratio + t - 1.0 - var_ratio.log()).sum(-1)


def quaternion_multiply(q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q r`` of ``(..., 4)`` quaternions ``(w, x, y, z)``: rotation r then q
    in the frame of q (``R(q r) = R(q) R(r)``)."""
    w1, x1, y1, z1 = q.unbind(-1)
    w2, x2, y2, z2 = r.unbind(-1)
    return torch.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        dim=-1,
    )


def quaternion_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``(..., 3)`` vectors ``v`` by unit quaternions ``q`` (``R(q) v``)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def quaternion_normalize(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Unit quaternion with ``w >= 0`` (the dataset's hemisphere)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)
    return torch.where(q[..., :1] < 0, -q, q)


def yaw_quaternion(angle: torch.Tensor) -> torch.Tensor:
    """Quaternion of a rotation by ``angle`` (rad) about z: ``(cos a/2, 0, 0, sin a/2)``."""
    half = 0.5 * angle
    zero = torch.zeros_like(angle)
    return torch.stack((half.cos(), zero, zero, half.sin()), dim=-1)


def control_velocities(actions: torch.Tensor, dt: float = DT) -> tuple[torch.Tensor, torch.Tensor]:
    """The robot at its command: ``v = (a_lin, 0, 0)``, rotation by ``a_ang * dt`` about z.

    ``actions`` ``(..., 2)`` ``[linear_x m/s, angular_z rad/s]`` -> ``(..., 3)``, ``(..., 4)``.
    """
    lin = torch.zeros(*actions.shape[:-1], 3, dtype=actions.dtype, device=actions.device)
    lin[..., 0] = actions[..., 0]
    return lin, yaw_quaternion(actions[..., 1] * dt)


def integrate_poses(
    position: torch.Tensor,
    orientation: torch.Tensor,
    linear_velocity: torch.Tensor,
    rotation: torch.Tensor,
    dt: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Integrate base-frame velocities from a start pose, one step of ``dt`` seconds at a time.

    ``position`` ``(B, 3)`` and ``orientation`` ``(B, 4)`` are the map-frame pose at ``t``;
    ``linear_velocity`` ``(B, H, 3)`` (m/s) and ``rotation`` ``(B, H, 4)`` are the velocity
    features of frames ``t+1 .. t+H`` (each over ``(t+k-1, t+k]`` in the base frame at its
    start). ``p_{k+1} = p_k + R_k v_{k+1} dt``, ``R_{k+1} = R_k q_{k+1}``. Returns the poses
    at ``t+1 .. t+H``: positions ``(B, H, 3)``, orientations ``(B, H, 4)``.
    """
    p, q = position, orientation
    positions, orientations = [], []
    for k in range(linear_velocity.shape[1]):
        p = p + quaternion_rotate(q, linear_velocity[:, k]) * dt
        q = quaternion_normalize(quaternion_multiply(q, rotation[:, k]))
        positions.append(p)
        orientations.append(q)
    return torch.stack(positions, 1), torch.stack(orientations, 1)


def kendall_quaternion_loss(
    q_pred: torch.Tensor, q_true: torch.Tensor, log_weight: torch.Tensor, norm: int = 1
) -> torch.Tensor:
    """Kendall & Cipolla (2017) rotation loss with learned weighting, per element ``(...)``.

    ``L_q = || q_true - q_pred / ||q_pred|| ||_norm``; the loss is ``L_q exp(-s) + s`` with the
    learned scalar ``s = log_weight`` (homoscedastic uncertainty). ``q_pred`` is unnormalised.
    """
    q_hat = q_pred / q_pred.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    err = torch.linalg.vector_norm(q_true - q_hat, ord=norm, dim=-1)
    return err * torch.exp(-log_weight) + log_weight
