"""Quaternion math in torch. Every quaternion is (..., 4) in w x y z order, unit norm.

All functions broadcast over leading dimensions and keep the input dtype and
device. Rotation vectors ("axis-angle") are (..., 3): axis times angle in rad.
Euler angles follow the z-y-x convention q = q_z(yaw) q_y(pitch) q_x(roll),
roll about the body x axis, pitch about y, yaw about the world z axis.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hmpzoo.utils.tensors import const

_EPS = 1e-9


def normalize(q: Tensor) -> Tensor:
    """q / |q|. (..., 4) -> (..., 4)"""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)


def standardize(q: Tensor) -> Tensor:
    """The same rotation with w >= 0. (..., 4) -> (..., 4)"""
    return torch.where(q[..., :1] < 0, -q, q)


def conjugate(q: Tensor) -> Tensor:
    """(w, -x, -y, -z): the inverse of a unit quaternion. (..., 4) -> (..., 4)"""
    return q * const((1.0, -1.0, -1.0, -1.0), q.device, q.dtype)  # one kernel (a cat of slices is four)


def inverse(q: Tensor) -> Tensor:
    """conjugate(q) / |q|^2 (valid for non-unit q too). (..., 4) -> (..., 4)"""
    return conjugate(q) / (q * q).sum(-1, keepdim=True).clamp_min(_EPS)


# (a ⊗ b)_k = sum_ij a_i b_j H[i, j, k] (w x y z): the 16 signed terms of the Hamilton product
_HAMILTON = [[0.0] * 4 for _ in range(16)]
for _i, _j, _k, _s in [
    (0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
    (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
    (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
    (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1),
]:  # fmt: skip
    _HAMILTON[4 * _i + _j][_k] = float(_s)
_HAMILTON_FLAT = tuple(v for row in _HAMILTON for v in row)


def multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a ⊗ b: rotate by b first, then by a. (..., 4), (..., 4) -> (..., 4)

    Three kernels (outer product, product with the sign table, sum) instead of the ~30 of the
    component formula: in the step loop on a GPU each kernel costs a launch."""
    outer = (a.unsqueeze(-1) * b.unsqueeze(-2)).flatten(-2)  # (..., 16): a_i b_j
    table = const(_HAMILTON_FLAT, a.device, a.dtype).view(16, 4)
    return (outer.unsqueeze(-1) * table).sum(-2)


def rotate(q: Tensor, v: Tensor) -> Tensor:
    """R(q) v: a vector in q's local frame expressed in the parent frame. (..., 4), (..., 3) -> (..., 3)"""
    w, u = q[..., :1], q[..., 1:]
    t = torch.linalg.cross(u, v, dim=-1)  # v' = v + 2 (w t + u x t), t = u x v: four kernels
    return torch.add(v, torch.addcmul(torch.linalg.cross(u, t, dim=-1), w, t), alpha=2.0)


def rotate_inverse(q: Tensor, v: Tensor) -> Tensor:
    """R(q)^T v: a parent-frame vector expressed in q's local frame. (..., 4), (..., 3) -> (..., 3)"""
    return rotate(conjugate(q), v)


def to_6d(q: Tensor) -> Tensor:
    """The first two columns of R(q), concatenated: a continuous orientation code (no q / -q ambiguity).
    (..., 4) -> (..., 6)"""
    shape = (*q.shape[:-1], 3)
    x, y = (const(e, q.device, q.dtype).expand(shape) for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))
    return torch.cat((rotate(q, x), rotate(q, y)), -1)


def from_axis_angle(rotvec: Tensor) -> Tensor:
    """Rotation vector (axis * angle, rad) to quaternion. (..., 3) -> (..., 4)"""
    angle = rotvec.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(half)/angle, with its limit 1/2 - angle^2/48 near zero
    small = angle < 1e-6
    k = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / angle.clamp_min(1e-12))
    return torch.cat([torch.cos(half), rotvec * k], dim=-1)


def to_axis_angle(q: Tensor) -> Tensor:
    """Quaternion to rotation vector with angle in [0, pi]. (..., 4) -> (..., 3)"""
    q = standardize(normalize(q))
    s = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    small = s < 1e-6
    k = torch.where(small, 2.0 / q[..., :1].clamp_min(1e-12), angle / s.clamp_min(1e-12))
    return q[..., 1:] * k


def angle_between(a: Tensor, b: Tensor) -> Tensor:
    """Angle (rad, [0, pi]) of the rotation taking b to a. (..., 4), (..., 4) -> (...)"""
    d = (a * b).sum(-1).abs().clamp(max=1.0)
    return 2.0 * torch.acos(d)


def slerp(q0: Tensor, q1: Tensor, t: Tensor | float) -> Tensor:
    """Spherical linear interpolation along the shorter arc; t in [0, 1]. (..., 4), (..., 4), (...) -> (..., 4)"""
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    if t.dim() < q0.dim():
        t = t.unsqueeze(-1)
    d = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(d < 0, -q1, q1)
    d = d.abs().clamp(max=1.0)
    theta = torch.acos(d)
    sin = torch.sin(theta)
    near = sin < 1e-6
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * theta) / sin.clamp_min(1e-12))
    w1 = torch.where(near, t, torch.sin(t * theta) / sin.clamp_min(1e-12))
    return normalize(w0 * q0 + w1 * q1)


def from_rpy(roll: Tensor, pitch: Tensor, yaw: Tensor) -> Tensor:
    """z-y-x Euler angles (rad) to quaternion q_z(yaw) q_y(pitch) q_x(roll). (...), (...), (...) -> (..., 4)"""
    cr, sr = torch.cos(0.5 * roll), torch.sin(0.5 * roll)
    cp, sp = torch.cos(0.5 * pitch), torch.sin(0.5 * pitch)
    cy, sy = torch.cos(0.5 * yaw), torch.sin(0.5 * yaw)
    return torch.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        dim=-1,
    )


def to_rpy(q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Quaternion to z-y-x Euler angles (roll, pitch, yaw), rad; pitch in [-pi/2, pi/2]. (..., 4) -> 3 x (...)"""
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = torch.asin((2.0 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw(q: Tensor) -> Tensor:
    """Heading angle (rad, (-pi, pi]) of the body x axis projected on the ground. (..., 4) -> (...)"""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(q: Tensor) -> Tensor:
    """The heading part of q: a rotation about world z by yaw(q). (..., 4) -> (..., 4)"""
    half = 0.5 * yaw(q)
    zero = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zero, zero, torch.sin(half)], dim=-1)


def projected_gravity(q: Tensor) -> Tensor:
    """The unit gravity direction (0, 0, -1) in q's local frame. (..., 4) -> (..., 3)"""
    return rotate_inverse(q, const((0.0, 0.0, -1.0), q.device, q.dtype).expand(q.shape[:-1] + (3,)))
