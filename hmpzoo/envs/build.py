"""Build the env a spec declares: simulation backend + motion library + task."""

from __future__ import annotations

from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.motion.library import MotionLibrary
from hmpzoo.sim import make_sim
from hmpzoo.tasks.tracking import TrackingTask
from hmpzoo.train.config import TrainSpec


def build_env(spec: TrainSpec) -> LocomotionEnv:
    """The tracking env of a train spec, on the spec's backend and device."""
    sim = make_sim(spec.robot, spec.sim)
    library = MotionLibrary.from_spec(spec.task.motions, sim.robot, device=sim.device, sampling=spec.task.sampling)
    task = TrackingTask(spec.task, library)
    return LocomotionEnv(sim, task, spec.randomization, spec.noise, seed=spec.seed,
                         history_length=spec.policy.history.length)  # fmt: skip
