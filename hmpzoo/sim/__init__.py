"""Batched G1 simulation behind one interface (`Sim`): C MuJoCo or mujoco-warp.

`make_sim(robot_spec, sim_spec)` builds the robot and the backend named by
`sim_spec.backend`; warp is imported only when the warp backend is asked for.
Imports here are lazy because `hmpzoo.assets.robot` itself imports
`hmpzoo.sim.config`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hmpzoo.assets.config import RobotSpec
    from hmpzoo.assets.robot import Robot
    from hmpzoo.sim.base import Sim
    from hmpzoo.sim.config import SimSpec


def make_sim(robot_spec: RobotSpec, sim_spec: SimSpec, robot: Robot | None = None) -> Sim:
    """The backend of `sim_spec.backend` for the G1 of `robot_spec` (or an already built `robot`)."""
    from hmpzoo.assets.robot import Robot

    robot = robot or Robot.build(robot_spec, sim_spec)
    if sim_spec.backend == "mujoco":
        from hmpzoo.sim.mujoco_backend import MujocoSim

        return MujocoSim(robot, sim_spec)
    if sim_spec.backend == "warp":
        from hmpzoo.sim.warp_backend import WarpSim

        _check_cuda(sim_spec.device)
        return WarpSim(robot, sim_spec)
    raise ValueError(f"unknown sim backend {sim_spec.backend!r} (mujoco | warp)")


def _check_cuda(device: str) -> None:
    """A CUDA device that this machine does not have is the user's to fix, before warp starts."""
    if not device.startswith("cuda"):
        return
    import torch

    from hmpzoo.sim.base import SimError

    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        seen = f"{torch.cuda.device_count()} CUDA devices" if torch.cuda.is_available() else "no CUDA device"
        raise SimError(f"sim.device {device!r}: this machine has {seen}; run on a GPU machine, or "
                       "--set sim.backend=mujoco --set sim.device=cpu (or sim.device=cpu with warp)")  # fmt: skip


def __getattr__(name: str):
    if name in ("Sim", "SimError", "SimOverflowError"):
        from hmpzoo.sim import base

        return getattr(base, name)
    if name == "SimSpec":
        from hmpzoo.sim.config import SimSpec

        return SimSpec
    raise AttributeError(f"module 'hmpzoo.sim' has no attribute {name!r}")


__all__ = ["Sim", "SimError", "SimOverflowError", "SimSpec", "make_sim"]
