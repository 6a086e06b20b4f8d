"""The tracking_fidelity protocol: how closely a tracking policy follows the clips of a motion set.

Rollouts start at sampled reference states (no RSI noise, no adaptive sampling, no
observation noise, pushes or randomization). Errors are taken against the reference
re-anchored on the robot's torso, over the tracked bodies, on every step before a
rollout's first tracking termination; a clip that ends is followed by a new sampled clip.
Each row names the clip a rollout started on and the one it was tracking at its first termination.
The policy observes proprio (N, 93), history (N, H, 93) and the motion command (N, 64).
"""

from __future__ import annotations

import torch

from hmpzoo.assets import g1
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.eval import metrics as M
from hmpzoo.eval.policies import Policy
from hmpzoo.eval.protocol import ProtocolSpec, protocols_dir
from hmpzoo.eval.results import Column, Table
from hmpzoo.motion.config import AdaptiveSamplingSpec, MotionSamplingSpec, ResetNoiseSpec
from hmpzoo.motion.library import MotionLibrary
from hmpzoo.sim.base import Sim
from hmpzoo.tasks.config import TrackingTaskSpec
from hmpzoo.tasks.tracking import TrackingTask


def motion_set_path(protocol: ProtocolSpec):
    """The protocol's motion set: a path relative to specs/ (or as given)."""
    p = protocols_dir().parent / protocol.tracking_fidelity.motion_set
    return p if p.exists() else protocol.tracking_fidelity.motion_set


@torch.inference_mode()
def run(policy: Policy, sim: Sim, protocol: ProtocolSpec) -> dict[str, Table]:
    s = protocol.tracking_fidelity
    sampling = MotionSamplingSpec(
        adaptive=AdaptiveSamplingSpec(enabled=False), reset_noise=ResetNoiseSpec(enabled=False)
    )
    library = MotionLibrary.from_spec(motion_set_path(protocol), sim.robot, device=sim.device, sampling=sampling)
    task = TrackingTask(TrackingTaskSpec(motions=motion_set_path(protocol), episode_length_s=protocol.duration_s + 1,
                                         sampling=sampling), library)  # fmt: skip
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=protocol.seed)
    names = list(g1.TRACKED_BODIES)
    steps, n = round(protocol.duration_s / env.dt), env.num_envs
    err = {k: torch.zeros(steps, n, device=env.device) for k in ("pos", "ori", "joint")}
    actions = torch.zeros(steps, n, g1.NUM_JOINTS, device=env.device)
    terminated = torch.zeros(steps, n, dtype=torch.bool, device=env.device)
    clip = torch.zeros(steps, n, dtype=torch.long, device=env.device)  # the clip each step is scored on
    obs = env.get_observations()
    policy.reset(torch.arange(n, device=env.device))
    for t in range(steps):
        a = policy.act(obs)
        clip[t] = task.clip  # resets (which resample clips) come after this step is scored
        # the state this action is scored on: after the step, before the env resets finished envs
        obs, _, dones, _ = env.step(a)
        pos, quat, ref_pos, ref_quat, q, ref_q = task.last_scored
        rp, rq = M.reference_in_robot_frame(ref_pos, ref_quat, pos, quat, names)
        err["pos"][t] = M.body_pos_error_mm(pos, rp, names, s.tracked_bodies) / 1000.0
        err["ori"][t] = M.body_orient_error_rad(quat, rq, names, s.tracked_bodies)
        err["joint"][t] = M.joint_pos_error_rad(q, ref_q)
        actions[t] = env.joint_action
        terminated[t] = task.last_terminated
        if dones.any():
            policy.reset(dones.nonzero().squeeze(-1))
    valid = M.valid_until_fall(terminated) if s.stop_on_termination else torch.ones_like(terminated)
    first = M.first_fall_step(terminated)  # (N,) -1: never terminated
    at_first = clip.gather(0, first.clamp_min(0).unsqueeze(0)).squeeze(0)
    clips_at_first = zip(at_first.tolist(), first.tolist(), strict=True)
    names_at_first = [library.clip_names[c] if f >= 0 else "" for c, f in clips_at_first]
    episodes = Table.from_columns(
        [Column(name="env", type="int"), Column(name="seed", type="int"),
         Column(name="body_pos_error_mm", type="float", unit="mm"),
         Column(name="body_orient_error_rad", type="float", unit="rad"),
         Column(name="joint_pos_error_rad", type="float", unit="rad"),
         Column(name="action_norm", type="float"), Column(name="action_rate", type="float"),
         Column(name="terminated", type="bool"), Column(name="scored_s", type="float", unit="s"),
         Column(name="start_clip", type="str", description="the clip the rollout started on"),
         Column(name="terminated_clip", type="str",
                description="the clip tracked at the first termination ('' if none)")],
        {"env": torch.arange(n), "seed": [protocol.seed] * n,
         "body_pos_error_mm": 1000.0 * M.masked_time_mean(err["pos"], valid),
         "body_orient_error_rad": M.masked_time_mean(err["ori"], valid),
         "joint_pos_error_rad": M.masked_time_mean(err["joint"], valid),
         "action_norm": M.action_norm(actions, valid), "action_rate": M.action_rate(actions, valid),
         "terminated": terminated.any(0), "scored_s": valid.sum(0).float() * env.dt,
         "start_clip": [library.clip_names[c] for c in clip[0].tolist()], "terminated_clip": names_at_first},
    )  # fmt: skip
    return {"episodes": episodes}
