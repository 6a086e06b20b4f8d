"""The motion command m_t of the paper (Sec. III-A), from a reference state. Pure torch.

m_t (N, 64) = [q̂ (29), q̂̇ (29), base planar velocity (2), yaw rate (1), base height (1),
               base roll (1), base pitch (1)]

The base is the root body (pelvis). The planar velocity is the base's world
linear velocity expressed in the heading frame (the base frame with roll and
pitch removed: rotated by -yaw about world z), x forward, y left, m/s. The yaw
rate is the world-z angular velocity, rad/s; the height is the base's world z,
m; roll and pitch are the z-y-x Euler angles of the base orientation, rad.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.utils import quat as Q

COMMAND_DIM = 2 * g1.NUM_JOINTS + 6  # 64
_J = g1.NUM_JOINTS
COMMAND_SLICES: dict[str, slice] = {
    "joint_pos": slice(0, _J),
    "joint_vel": slice(_J, 2 * _J),
    "base_lin_vel_xy_h": slice(2 * _J, 2 * _J + 2),
    "yaw_rate": slice(2 * _J + 2, 2 * _J + 3),
    "base_height": slice(2 * _J + 3, 2 * _J + 4),
    "base_roll": slice(2 * _J + 4, 2 * _J + 5),
    "base_pitch": slice(2 * _J + 5, 2 * _J + 6),
}


def motion_command(
    joint_pos: Tensor,
    joint_vel: Tensor,
    base_pos_w: Tensor,
    base_quat_w: Tensor,
    base_lin_vel_w: Tensor,
    base_ang_vel_w: Tensor,
) -> Tensor:
    """m_t from the reference: joint_pos, joint_vel (N, 29); base_pos_w, base_lin_vel_w,
    base_ang_vel_w (N, 3) world frame; base_quat_w (N, 4) w x y z world frame. -> (N, 64)"""
    v_h = Q.rotate_inverse(Q.yaw_quat(base_quat_w), base_lin_vel_w)[..., :2]
    roll, pitch, _ = Q.to_rpy(base_quat_w)
    return torch.cat(
        [
            joint_pos,
            joint_vel,
            v_h,
            base_ang_vel_w[..., 2:3],
            base_pos_w[..., 2:3],
            roll.unsqueeze(-1),
            pitch.unsqueeze(-1),
        ],
        dim=-1,
    )
