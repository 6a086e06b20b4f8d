"""The batched-simulation interface. Nothing above `hmpzoo.sim` knows which backend runs.

A `Sim` holds `num_envs` G1 worlds. All state is exposed as torch tensors on
`device`, refreshed after every `reset` and `step`. Quaternions are w x y z;
`_w` is world frame. Body tensors index the 30 robot bodies in MuJoCo order
(`robot.body_names`), world body excluded.

The views are float32 and read-only by contract: on the mujoco backend they are
copies of the float64 `MjData` state, on warp they are the state itself. Change
state only through `reset`, `step` and `kick`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor

from hmpzoo.assets.robot import Robot
from hmpzoo.sim.config import SimSpec
from hmpzoo.sim.kinematics import nominal_state


class SimError(RuntimeError):
    """A simulation failure the user can act on (the message says how)."""


class SimOverflowError(SimError):
    """A contact or constraint buffer overflowed: the physics of those worlds is wrong, not just slow."""


class Sim(ABC):
    """N G1 worlds stepped together at the control rate (`spec.substeps` physics steps a call)."""

    robot: Robot
    spec: SimSpec
    num_envs: int
    device: torch.device

    # --- state views, refreshed by reset() and step() -------------------------------
    qpos: Tensor  # (N, 36) free joint [pos(3), quat wxyz(4)] then 29 joints, MuJoCo order
    qvel: Tensor  # (N, 35) free joint [lin vel world(3), ang vel base frame(3)] then 29 joints
    body_pos_w: Tensor  # (N, 30, 3) body frame origins
    body_quat_w: Tensor  # (N, 30, 4) body frame orientations, w x y z
    body_lin_vel_w: Tensor  # (N, 30, 3) linear velocity of each body frame origin, world frame
    body_ang_vel_w: Tensor  # (N, 30, 3) angular velocity, world frame
    foot_contact: Tensor  # (N, 2) bool, left/right foot touches the floor
    self_contact: Tensor  # (N,) bool, two robot geoms press with a normal force > g1.SELF_CONTACT_FORCE_N
    sensordata: Tensor  # (N, nsensordata) the model's sensors (IMU gyro, velocimeter, ...)
    nan_reset: Tensor  # (N,) bool, the world went non-finite in the last step and was reset
    overflowed: Tensor  # (N,) bool, a contact/constraint buffer overflowed since the env's last reset

    # --- per-env parameters ---------------------------------------------------------
    encoder_bias: Tensor  # (N, 29) rad, added to measured joint positions and seen by the PD loop
    foot_friction: Tensor  # (N,) sliding friction of the feet's collision geoms (privileged info)
    com_offset: dict[str, Tensor]  # body name -> (N, 3) COM shift, body frame, of bodies set so far

    @property
    def joint_pos(self) -> Tensor:
        """(N, 29) measured joint positions (true + encoder bias), g1.JOINT_NAMES order."""
        return self.qpos[:, 7:] + self.encoder_bias

    @property
    def joint_vel(self) -> Tensor:
        """(N, 29) joint velocities."""
        return self.qvel[:, 6:]

    @abstractmethod
    def reset(self, env_ids: Tensor, qpos: Tensor, qvel: Tensor) -> None:
        """Set the state of envs `env_ids` (n,) to qpos (n, 36), qvel (n, 35); runs kinematics."""

    @abstractmethod
    def step(self, targets: Tensor) -> None:
        """Hold joint position targets (N, 29) for `spec.substeps` physics steps.

        The PD loop sees the biased encoder, so the applied target is `targets - encoder_bias`.
        A world that turns non-finite is reset to the nominal keyframe and flagged in `nan_reset`.
        """

    @abstractmethod
    def set_foot_friction(self, env_ids: Tensor, friction: Tensor) -> None:
        """Sliding friction (n,) of both feet's collision geoms in envs `env_ids`."""

    @abstractmethod
    def set_com_offset(self, env_ids: Tensor, body: str, offset: Tensor) -> None:
        """Shift the centre of mass of `body` by offset (n, 3), body frame, from its nominal value."""

    def kick(self, env_ids: Tensor, dv: Tensor) -> None:
        """Add dv (n, 6) = [linear world (3), angular base frame (3)] to the base velocity."""
        qvel = self.qvel[env_ids].clone()
        qvel[:, :6] += dv
        self.reset(env_ids, self.qpos[env_ids].clone(), qvel)

    def reset_nominal(self, env_ids: Tensor) -> None:
        """Reset envs `env_ids` (n,) to the nominal keyframe at rest."""
        qpos, qvel = nominal_state(self.robot, len(env_ids), self.device)
        self.reset(env_ids, qpos, qvel)

    def set_encoder_bias(self, env_ids: Tensor, bias: Tensor) -> None:
        """Encoder bias (n, 29) rad for envs `env_ids`."""
        self.encoder_bias[env_ids] = bias.to(self.encoder_bias)

    def close(self) -> None:  # noqa: B027 (optional hook)
        """Release threads or device memory; the default has nothing to release."""
