"""Quaternion and Euler-angle helpers on torch tensors.

Conventions: quaternions are ``(x, y, z, w)`` in the last dimension, angles in radians, every
function is batched over any leading dimensions. Rotations act on column vectors
(``v' = R v``) and ``quat_mul(a, b)`` applies ``b`` first, then ``a``. Euler angles are the
simulator's *intrinsic* XYZ chain, ``R = Rx(a0) @ Ry(a1) @ Rz(a2)`` (MuJoCo's stacked x, y, z
hinges; scipy's ``Rotation.from_euler("XYZ", ...)``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "quat_mul",
    "quat_conjugate",
    "quat_normalize",
    "quat_identity",
    "quat_rotate",
    "quat_from_axis_angle",
    "quat_angle",
    "slerp",
    "quat_to_matrix",
    "quat_to_euler_xyz",
    "euler_xyz_to_quat",
    "euler_xyz_other_branch",
    "euler_xyz_pick_branch",
    "limit_violation",
    "wrap_to_pi",
    "euler_xyz_branch_path",
    "quat_twist_angle",
    "quat_to_exp_map",
    "exp_map_to_quat",
    "quat_to_tan_norm",
    "calc_heading",
    "calc_heading_quat",
    "calc_heading_quat_inv",
]


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (rotate by ``b``, then by ``a``); (..., 4) x (..., 4) -> (..., 4)."""
    x1, y1, z1, w1 = a.unbind(-1)
    x2, y2, z2, w2 = b.unbind(-1)
    return torch.stack(
        (
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ),
        dim=-1,
    )


def quat_conjugate(q: Tensor) -> Tensor:
    """Conjugate (the inverse of a unit quaternion); (..., 4) -> (..., 4)."""
    return torch.cat((-q[..., :3], q[..., 3:]), dim=-1)


def quat_normalize(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Scale to unit norm; (..., 4) -> (..., 4)."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_identity(shape: tuple[int, ...], dtype=torch.float32, device=None) -> Tensor:
    """Identity rotations of the given leading shape; -> (*shape, 4)."""
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 3] = 1.0
    return q


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors by unit quaternions; (..., 4), (..., 3) -> (..., 3)."""
    shape = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    q, v = q.expand(*shape, 4), v.expand(*shape, 3)
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * torch.linalg.cross(u, v)
    return v + w * t + torch.linalg.cross(u, t)


def quat_from_axis_angle(axis: Tensor, angle: Tensor) -> Tensor:
    """Rotation of ``angle`` (...) [rad] about unit ``axis`` (..., 3) -> (..., 4)."""
    half = 0.5 * angle.unsqueeze(-1)
    return torch.cat((axis * torch.sin(half), torch.cos(half)), dim=-1)


def quat_angle(q: Tensor) -> Tensor:
    """Rotation angle in [0, pi] of unit quaternions (sign-invariant); (..., 4) -> (...)."""
    return 2.0 * torch.atan2(q[..., :3].norm(dim=-1), q[..., 3].abs())


def slerp(q0: Tensor, q1: Tensor, t: Tensor | float) -> Tensor:
    """Spherical interpolation along the shorter arc; (..., 4), (..., 4), t (...) in [0, 1] -> (..., 4)."""
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    t = t.unsqueeze(-1)
    cos = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(cos < 0.0, -q1, q1)
    cos = cos.abs().clamp(max=1.0)
    theta = torch.acos(cos)
    sin = torch.sin(theta)
    near = sin < 1e-6
    safe_sin = torch.where(near, torch.ones_like(sin), sin)
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * theta) / safe_sin)
    w1 = torch.where(near, t, torch.sin(t * theta) / safe_sin)
    return quat_normalize(w0 * q0 + w1 * q1)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices of unit quaternions; (..., 4) -> (..., 3, 3)."""
    x, y, z, w = q.unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def quat_to_euler_xyz(q: Tensor, gimbal_eps: float = 1e-7) -> Tensor:
    """Intrinsic XYZ angles ``(a0, a1, a2)`` with ``a1`` in [-pi/2, pi/2], a0, a2 in (-pi, pi]; (..., 4) -> (..., 3).

    At gimbal lock (``cos a1 < gimbal_eps``) only ``a0 +- a2`` is defined; ``a2`` is set to 0.
    The other equivalent triple is :func:`euler_xyz_other_branch`.
    """
    x, y, z, w = q.unbind(-1)
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - z * w)
    r02 = 2 * (x * z + y * w)
    r12 = 2 * (y * z - x * w)
    r22 = 1 - 2 * (x * x + y * y)
    r11 = 1 - 2 * (x * x + z * z)
    r21 = 2 * (y * z + x * w)
    cos_b = torch.sqrt(r00 * r00 + r01 * r01)
    b = torch.atan2(r02, cos_b)
    lock = cos_b < gimbal_eps
    a = torch.where(lock, torch.atan2(r21, r11), torch.atan2(-r12, r22))
    c = torch.where(lock, torch.zeros_like(b), torch.atan2(-r01, r00))
    return torch.stack((a, b, c), dim=-1)


def euler_xyz_to_quat(angles: Tensor) -> Tensor:
    """``Rx(a0) Ry(a1) Rz(a2)`` as quaternions; (..., 3) -> (..., 4)."""
    half = 0.5 * angles
    s, c = torch.sin(half), torch.cos(half)
    zero = torch.zeros_like(half[..., 0])
    qx = torch.stack((s[..., 0], zero, zero, c[..., 0]), dim=-1)
    qy = torch.stack((zero, s[..., 1], zero, c[..., 1]), dim=-1)
    qz = torch.stack((zero, zero, s[..., 2], c[..., 2]), dim=-1)
    return quat_mul(quat_mul(qx, qy), qz)


def wrap_to_pi(angle: Tensor) -> Tensor:
    """Map angles to [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def euler_xyz_other_branch(angles: Tensor) -> Tensor:
    """The second XYZ triple of the same rotation, ``(a0 + pi, pi - a1, a2 + pi)`` wrapped; (..., 3) -> (..., 3)."""
    a, b, c = angles.unbind(-1)
    return wrap_to_pi(torch.stack((a + math.pi, math.pi - b, c + math.pi), dim=-1))


def limit_violation(angle: Tensor, lower: Tensor, upper: Tensor, circular: bool = False) -> Tensor:
    """How far [rad] angles lie outside [lower, upper] (0 inside); broadcast elementwise.

    ``circular=True`` measures the distance on the circle (the angle may be shifted by 2 pi).
    """
    if not circular:
        return (lower - angle).clamp_min(0.0) + (angle - upper).clamp_min(0.0)
    shifts = (-2.0 * math.pi, 0.0, 2.0 * math.pi)
    return torch.stack([limit_violation(angle + s, lower, upper) for s in shifts]).amin(0)


def euler_xyz_pick_branch(angles: Tensor, lower: Tensor, upper: Tensor, tol: float = 1e-6) -> Tensor:
    """Per triple, the XYZ branch with the smaller total (circular) limit violation; ties keep ``angles``.

    angles (..., 3) from :func:`quat_to_euler_xyz`; lower/upper (..., 3) [rad], broadcast.
    """
    other = euler_xyz_other_branch(angles)
    cost = limit_violation(angles, lower, upper, circular=True).sum(-1)
    cost_other = limit_violation(other, lower, upper, circular=True).sum(-1)
    return torch.where((cost_other < cost - tol).unsqueeze(-1), other, angles)


def euler_xyz_branch_path(angles: Tensor, lower: Tensor, upper: Tensor, switch_cost: float = 0.3) -> Tensor:
    """Per frame of a trajectory of principal XYZ triples (T, J, 3), it or its other branch, by Viterbi.

    Minimises, over the whole trajectory, the summed circular limit violation [rad] plus
    ``switch_cost`` times the wrapped L1 jump [rad] between consecutive frames, so the branch only
    changes where that pays off (``switch_cost=0``: :func:`euler_xyz_pick_branch` per frame).
    lower/upper (J, 3) [rad]. Returns the chosen triples, (T, J, 3).
    """
    cand = torch.stack((angles, euler_xyz_other_branch(angles)), dim=1)  # (T, 2, J, 3)
    unary = limit_violation(cand, lower, upper, circular=True).sum(-1)  # (T, 2, J)
    unary[:, 1] += 1e-9  # ties keep the principal branch
    jump = wrap_to_pi(cand[1:, :, None] - cand[:-1, None]).abs().sum(-1)  # (T-1, now, before, J)
    unary, trans = unary.cpu().double().numpy(), switch_cost * jump.cpu().double().numpy()
    cost, back = unary[0], np.zeros(unary.shape, dtype=np.int64)
    for t in range(1, unary.shape[0]):
        total = cost[None] + trans[t - 1]  # (now, before, J)
        back[t] = total.argmin(1)
        cost = total.min(1) + unary[t]
    state = np.zeros((unary.shape[0], unary.shape[2]), dtype=np.int64)
    state[-1] = cost.argmin(0)
    for t in range(unary.shape[0] - 1, 0, -1):
        state[t - 1] = np.take_along_axis(back[t], state[t][None], 0)[0]
    other = torch.as_tensor(state, device=angles.device).bool().unsqueeze(-1)
    return torch.where(other, cand[:, 1], cand[:, 0])


def quat_twist_angle(q: Tensor, axis: Tensor) -> Tensor:
    """Angle in [-pi, pi) of the twist of ``q`` (..., 4) about unit ``axis`` (3,) (swing-twist split) -> (...)."""
    proj = (q[..., :3] * axis).sum(-1)
    return wrap_to_pi(2.0 * torch.atan2(proj, q[..., 3]))


def quat_to_exp_map(q: Tensor) -> Tensor:
    """Axis * angle (angle in [0, pi]) of unit quaternions; (..., 4) -> (..., 3)."""
    q = torch.where(q[..., 3:] < 0.0, -q, q)
    v, w = q[..., :3], q[..., 3]
    n = v.norm(dim=-1)
    angle = 2.0 * torch.atan2(n, w)
    small = n < 1e-8
    scale = torch.where(small, 2.0 / w.clamp_min(1e-8), angle / torch.where(small, torch.ones_like(n), n))
    return v * scale.unsqueeze(-1)


def exp_map_to_quat(e: Tensor) -> Tensor:
    """Inverse of :func:`quat_to_exp_map`; (..., 3) -> (..., 4)."""
    angle = e.norm(dim=-1, keepdim=True)
    small = angle < 1e-6
    safe = torch.where(small, torch.ones_like(angle), angle)
    sinc = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(0.5 * angle) / safe)
    return torch.cat((e * sinc, torch.cos(0.5 * angle)), dim=-1)


def quat_to_tan_norm(q: Tensor) -> Tensor:
    """AMP's 6D rotation feature: the rotated x axis then the rotated z axis; (..., 4) -> (..., 6)."""
    m = quat_to_matrix(q)
    return torch.cat((m[..., :, 0], m[..., :, 2]), dim=-1)


def calc_heading(q: Tensor) -> Tensor:
    """Yaw [rad] of the rotated x axis about world z; (..., 4) -> (...)."""
    x, y, z, w = q.unbind(-1)
    return torch.atan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z))


def _yaw_quat(yaw: Tensor) -> Tensor:
    zero = torch.zeros_like(yaw)
    return torch.stack((zero, zero, torch.sin(0.5 * yaw), torch.cos(0.5 * yaw)), dim=-1)


def calc_heading_quat(q: Tensor) -> Tensor:
    """The yaw-only rotation with the heading of ``q``; (..., 4) -> (..., 4)."""
    return _yaw_quat(calc_heading(q))


def calc_heading_quat_inv(q: Tensor) -> Tensor:
    """Inverse of :func:`calc_heading_quat` (turns the character to face +x); (..., 4) -> (..., 4)."""
    return _yaw_quat(-calc_heading(q))
