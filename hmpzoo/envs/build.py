"""Build the env a train spec declares: simulation backend + task + action interface.

    tracking                      motion library + TrackingTask, joint targets (the expert)
    velocity | navigation | recovery + policy type code   the task, HMPAction over the frozen HMP `policy.hmp`
    velocity | navigation | recovery + policy type joint  the task, joint targets (the baseline)

The HMP reference is resolved by `hmpzoo.zoo.refs.resolve` (zoo id, hf://..., or a local folder) and loaded
strictly on the sim's device; the env's history length is then the HMP's (its encoder reads it).
"""

from __future__ import annotations

from hmpzoo.cli.errors import UserError
from hmpzoo.envs.env import ActionInterface, LocomotionEnv
from hmpzoo.envs.hmp_action import HMPAction
from hmpzoo.models.hmp import HMP
from hmpzoo.sim import make_sim
from hmpzoo.train.config import TrainSpec


def build_task(spec: TrainSpec, sim):
    """The task object of a train spec, its data (motion sets) on the sim's device."""
    t = spec.task
    if t.name == "tracking":
        from hmpzoo.motion.library import MotionLibrary
        from hmpzoo.tasks.tracking import TrackingTask

        library = MotionLibrary.from_spec(t.motions, sim.robot, device=sim.device, sampling=t.sampling)
        return TrackingTask(t, library)
    if t.name == "velocity":
        from hmpzoo.tasks.velocity import VelocityTask

        return VelocityTask(t)
    if t.name == "navigation":
        from hmpzoo.tasks.navigation import NavigationTask

        return NavigationTask(t)
    from hmpzoo.tasks.recovery import RecoveryTask

    return RecoveryTask.from_spec(t, sim.robot, device=sim.device)


def build_action(spec: TrainSpec, device) -> ActionInterface | None:
    """HMPAction for a code policy (the HMP resolved, loaded, frozen and checked); None (joint targets) else."""
    p = spec.policy
    if p.type != "code":
        return None
    from hmpzoo.zoo.checkpoint import CheckpointError
    from hmpzoo.zoo.manifest import ZooError
    from hmpzoo.zoo.refs import resolve

    try:
        folder = resolve(p.hmp)
        hmp = HMP.from_pretrained(folder)  # on the CPU first: checked before anything touches the device
    except (ZooError, CheckpointError) as e:
        raise UserError(f"policy.hmp: {e}") from None
    if p.estimator is not None and hmp.spec.rvq.estimator != p.estimator:
        raise UserError(f"policy.hmp: {p.hmp} was distilled with estimator {hmp.spec.rvq.estimator!r}; the spec "
                        f"expects {p.estimator!r}")  # fmt: skip
    try:
        action = HMPAction(hmp, p.active_depth, device, folder)
    except ValueError as e:  # active depth or dimensions that do not fit this HMP
        raise UserError(f"policy: {e}") from None
    return action


def build_env(spec: TrainSpec) -> LocomotionEnv:
    """The env of a train spec, on the spec's backend and device."""
    if spec.is_base:
        raise UserError(f"{spec.name}: a {spec.task.name} spec without `policy:` is a base to extend, not a run")
    action = build_action(spec, spec.sim.device)  # first: a missing HMP is reported before the sim is built
    sim = make_sim(spec.robot, spec.sim)
    history = action.hmp.spec.history.length if isinstance(action, HMPAction) else spec.policy.history.length
    return LocomotionEnv(sim, build_task(spec, sim), spec.randomization, spec.noise, action=action,
                         history_length=history, seed=spec.seed, per_env_streams=False)  # fmt: skip
