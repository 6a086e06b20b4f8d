"""Derivations both backends share, so the two agree by construction.

Everything here is a pure function of the backend's raw buffers (torch or numpy)
and the compiled model. MuJoCo conventions: `cvel` is the body's spatial velocity
[angular(3), linear(3)] in world orientation, the linear part taken at the
centre of mass of the body's kinematic tree (`subtree_com[body_rootid]`).
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from torch import Tensor

from hmpzoo.assets.robot import Robot

# Kinds of collision geom, the vocabulary of contact classification.
GEOM_STATIC = 0  # world geoms (the floor)
GEOM_LEFT_FOOT = 1
GEOM_RIGHT_FOOT = 2
GEOM_ROBOT = 3  # any other robot geom


def body_lin_vel_w(cvel, xpos, root_com, out):
    """Linear velocity of each body frame origin, world frame: v_com + w x (xpos - com), into `out`.

    cvel: (N, B, 6) [ang, lin] at the tree's subtree COM, world orientation;
    xpos: (N, B, 3) body frame origins, world frame; root_com: (N, B, 3) subtree COM
    of each body's root (`subtree_com[:, body_rootid]`). out: (N, B, 3), written and
    returned. Works on numpy arrays and torch tensors alike (elementwise ops only, so
    the C backend's hot path never enters torch's intra-op thread pool).
    """
    r = xpos - root_com
    w0, w1, w2 = cvel[..., 0], cvel[..., 1], cvel[..., 2]
    r0, r1, r2 = r[..., 0], r[..., 1], r[..., 2]
    out[..., 0] = cvel[..., 3] + (w1 * r2 - w2 * r1)
    out[..., 1] = cvel[..., 4] + (w2 * r0 - w0 * r2)
    out[..., 2] = cvel[..., 5] + (w0 * r1 - w1 * r0)
    return out


def geom_kinds(robot: Robot) -> np.ndarray:
    """(ngeom,) int8: GEOM_STATIC for world geoms, GEOM_LEFT/RIGHT_FOOT for foot geoms, else GEOM_ROBOT."""
    m = robot.model
    kinds = np.where(m.geom_bodyid == 0, GEOM_STATIC, GEOM_ROBOT).astype(np.int8)
    left = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "left_ankle_roll_link")
    right = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "right_ankle_roll_link")
    for g in robot.foot_geom_ids:
        kinds[g] = GEOM_LEFT_FOOT if m.geom_bodyid[g] == left else GEOM_RIGHT_FOOT
        if m.geom_bodyid[g] not in (left, right):
            raise ValueError(f"foot geom {m.geom(g).name} is not on an ankle roll link")
    return kinds


def classify_contacts(k1, k2):
    """Contact pairs by geom kind -> (left_foot, right_foot, self) boolean arrays (numpy or torch).

    A foot contact is a foot geom touching a static (world) geom; a self contact
    is two robot geoms touching (feet included). k1, k2: (C,) kinds of each pair's geoms.
    """
    s1, s2 = k1 == GEOM_STATIC, k2 == GEOM_STATIC
    left = ((k1 == GEOM_LEFT_FOOT) & s2) | ((k2 == GEOM_LEFT_FOOT) & s1)
    right = ((k1 == GEOM_RIGHT_FOOT) & s2) | ((k2 == GEOM_RIGHT_FOOT) & s1)
    return left, right, ~s1 & ~s2


CONTACT_LEFT_FOOT, CONTACT_RIGHT_FOOT, CONTACT_SELF = 1, 2, 4


def contact_pair_codes(kinds: np.ndarray) -> np.ndarray:
    """(ngeom, ngeom) int8 lookup: the classify_contacts() verdict of each geom pair as bits
    CONTACT_LEFT_FOOT | CONTACT_RIGHT_FOOT | CONTACT_SELF. kinds: (ngeom,) from geom_kinds()."""
    k1, k2 = np.meshgrid(kinds, kinds, indexing="ij")
    left, right, own = classify_contacts(k1, k2)
    return (left * CONTACT_LEFT_FOOT + right * CONTACT_RIGHT_FOOT + own * CONTACT_SELF).astype(np.int8)


def nominal_state(robot: Robot, n: int, device: torch.device | str = "cpu") -> tuple[Tensor, Tensor]:
    """The nominal keyframe repeated n times: qpos (n, nq), qvel (n, nv) zeros, float32."""
    qpos = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32, device=device).expand(n, -1).clone()
    return qpos, torch.zeros(n, robot.model.nv, dtype=torch.float32, device=device)


# MuJoCo's own limit for a sane state (mjMAXVAL): beyond it mj_check* resets a world.
MAX_STATE_VALUE = 1e10


def bad_worlds(qpos: Tensor, qvel: Tensor) -> Tensor:
    """(N,) bool: a world whose qpos (N, nq) or qvel (N, nv) holds NaN, Inf or |x| >= 1e10."""
    ok = (qpos.abs() < MAX_STATE_VALUE).all(1) & (qvel.abs() < MAX_STATE_VALUE).all(1)
    return ~ok
