"""The codebook protocol: the latent-space structure of an HMP on expert rollouts (paper Sec. V-A and V-D).

Needs an HMP and the expert it was distilled from. The policy reference is the HMP folder
(`runs/NAME/hmp`); its expert is the `expert/` folder beside it, which distillation writes
(`hmpzoo.eval.policies.HMPCheckpoint.load_expert`). Rollouts use the tracking env of
`tracking_fidelity` (sampled reference starts, no RSI noise, no observation noise, pushes or
randomization) on the protocol's motion set.

1. Expert rollouts (`episodes`, `stages`): the EXPERT acts for duration_s in every env (episodes
   that terminate are reset to a new sampled clip, as in distillation); at every step the HMP
   with its reference encoder encodes (p, eta, m) with all M stages (eval mode: nothing updates):
       y = z_ref - z_prop, y_hat = sum_m e^(m), r^(1) = y, r^(m+1) = r^(m) - e^(m).
   Per rollout, means over its steps of: |y_hat| (`yhat_norm`), |y| (`y_norm`), |y - y_hat|
   (`quant_error`), |r^(c+1)| = |y - sum_{m<=c} e^(m)| (`coarse_residual`, c = coarse_stages),
   |sum_{m>c} e^(m)| (`fine_refinement`), the action MSE mean_j (a_hmp - a_exp)^2 (`action_mse`),
   and the distillation losses as training defines them (per-dimension means, `distill_loss`):
   L_m = mean_d (z_hat - z_prop)^2 (`loss_magnitude`), L_q = beta / M sum_m mean_d (r^(m) - e^(m))^2
   (`loss_commit`), and L_r = mean_d |dz_prop|^2 + mean_d |dy_hat|^2 over consecutive steps of the
   same episode (`loss_temporal`). Per stage (pooled over all steps and rollouts): perplexity exp(H)
   of the code histogram (`metrics.code_perplexity`), code usage, mean |r^(m+1)| and mean |e^(m)|.
2. Ablation rollouts (`ablations`): the reference encoder + HMP itself acts, in full ("none"), with
   y_hat = 0 ("no_residual": D sees z_prop only) and with z_prop = 0 ("no_prop": D sees y_hat only).
   Tracking terminations are switched off (a falling robot is not reset), and a rollout `fell` if the
   shared fall definition (`metrics.is_fallen`, torso tilt > 70 deg) holds at some step.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hmpzoo.cli.errors import UserError
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.eval import metrics as M
from hmpzoo.eval.policies import Policy
from hmpzoo.eval.protocol import ProtocolSpec, protocols_dir
from hmpzoo.eval.results import Column, Table
from hmpzoo.models.expert import ExpertPolicy
from hmpzoo.models.hmp import HMP
from hmpzoo.motion.config import AdaptiveSamplingSpec, MotionSamplingSpec, ResetNoiseSpec
from hmpzoo.motion.library import MotionLibrary
from hmpzoo.sim.base import Sim
from hmpzoo.tasks.config import TrackingTaskSpec
from hmpzoo.tasks.tracking import TrackingTask

ABLATIONS = ("none", "no_residual", "no_prop")
_NEVER = 1.0e9  # termination limits that no state reaches: tracking terminations off


def tracking_env(sim: Sim, protocol: ProtocolSpec, history: int, terminate: bool) -> tuple[LocomotionEnv, TrackingTask]:
    """The evaluation tracking env on the protocol's motion set, history of `history` steps.

    `terminate=False` switches the tracking terminations off."""
    p = protocols_dir().parent / protocol.codebook.motion_set
    motions = p if p.exists() else protocol.codebook.motion_set
    sampling = MotionSamplingSpec(
        adaptive=AdaptiveSamplingSpec(enabled=False), reset_noise=ResetNoiseSpec(enabled=False)
    )
    library = MotionLibrary.from_spec(motions, sim.robot, device=sim.device, sampling=sampling)
    limits = {} if terminate else dict(anchor_height_limit=_NEVER, gravity_z_limit=_NEVER,
                                       end_effector_height_limit=_NEVER)  # fmt: skip
    spec = TrackingTaskSpec(motions=motions, episode_length_s=protocol.duration_s + 1, sampling=sampling, **limits)
    task = TrackingTask(spec, library)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=protocol.seed,
                        history_length=history)  # fmt: skip
    return env, task


def _models(policy: Policy, protocol: ProtocolSpec) -> tuple[HMP, ExpertPolicy]:
    if not (hasattr(policy, "model") and isinstance(policy.model, HMP) and hasattr(policy, "load_expert")):
        raise UserError(f"protocol {protocol.name}: {policy.name} is not an HMP checkpoint (model_type hmp); "
                        "the codebook protocol analyses an HMP and its expert")  # fmt: skip
    hmp, s = policy.model, protocol.codebook
    r = hmp.spec.rvq
    if (r.stages, r.codes) != (s.num_stages, s.num_codes):
        raise UserError(f"protocol {protocol.name} is for M = {s.num_stages}, K = {s.num_codes}; {policy.name} "
                        f"has M = {r.stages}, K = {r.codes} (override codebook.num_stages / num_codes)")  # fmt: skip
    return hmp.eval(), policy.load_expert().eval()


@torch.inference_mode()
def run(policy: Policy, sim: Sim, protocol: ProtocolSpec) -> dict[str, Table]:
    """Expert rollouts encoded by the HMP, then the HMP's ablations acting; tables episodes, stages, ablations."""
    hmp, expert = _models(policy, protocol)
    episodes, stages = _expert_rollouts(hmp, expert, sim, protocol)
    return {"episodes": episodes, "stages": stages, "ablations": _ablation_rollouts(hmp, sim, protocol)}


def _expert_rollouts(hmp: HMP, expert: ExpertPolicy, sim: Sim, protocol: ProtocolSpec) -> tuple[Table, Table]:
    env, task = tracking_env(sim, protocol, hmp.spec.history.length, terminate=True)
    c, beta = protocol.codebook.coarse_stages, hmp.spec.rvq.beta
    Ms, n, dev = hmp.spec.rvq.stages, env.num_envs, env.device
    steps = round(protocol.duration_s / env.dt)
    keys = ("yhat_norm", "y_norm", "quant_error", "coarse_residual", "fine_refinement", "action_mse",
            "loss_magnitude", "loss_commit")  # fmt: skip
    per_step = {k: torch.zeros(steps, n, device=dev) for k in keys}
    temporal = torch.zeros(max(steps - 1, 1), n, device=dev)
    indices = torch.zeros(steps, n, Ms, dtype=torch.long, device=dev)
    res_norm, code_norm = torch.zeros(Ms, device=dev), torch.zeros(Ms, device=dev)
    done = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    terminated = torch.zeros(n, dtype=torch.bool, device=dev)
    prev: tuple[Tensor, Tensor] | None = None
    obs = env.get_observations()
    for t in range(steps):
        p, h, m = obs["proprio"], obs["history"], obs["command"]
        out = hmp.forward_train(p, h, m)  # eval mode: all M stages, no updates
        a_exp = expert(p, h, m)
        codes = out.rvq.codes  # M tensors (N, d)
        r, commit = out.y, torch.zeros(n, device=dev)
        for i, e in enumerate(codes):
            commit += (r - e).pow(2).mean(-1)
            r = r - e
            res_norm[i] += r.norm(dim=-1).sum()
            code_norm[i] += e.norm(dim=-1).sum()
            if i + 1 == c:
                per_step["coarse_residual"][t] = r.norm(dim=-1)
        per_step["fine_refinement"][t] = torch.stack(codes[c:]).sum(0).norm(dim=-1)
        per_step["yhat_norm"][t] = out.yhat.norm(dim=-1)
        per_step["y_norm"][t] = out.y.norm(dim=-1)
        per_step["quant_error"][t] = (out.y - out.yhat).norm(dim=-1)
        per_step["action_mse"][t] = (out.action - a_exp).pow(2).mean(-1)
        per_step["loss_magnitude"][t] = (out.zhat - out.z_prop).pow(2).mean(-1)
        per_step["loss_commit"][t] = beta * commit / Ms
        if prev is not None:
            temporal[t - 1] = (out.z_prop - prev[0]).pow(2).mean(-1) + (out.yhat - prev[1]).pow(2).mean(-1)
        prev = (out.z_prop, out.yhat)
        indices[t] = out.rvq.indices
        obs, _, dones, _ = env.step(a_exp)
        done[t], terminated = dones, terminated | task.last_terminated
    pair_valid = ~done[:-1] if steps > 1 else torch.zeros(1, n, dtype=torch.bool, device=dev)
    cols = [Column(name="env", type="int"), Column(name="seed", type="int")]
    cols += [Column(name=k, type="float") for k in (*keys[:6], "loss_magnitude", "loss_temporal", "loss_commit")]
    cols += [Column(name="terminated", type="bool"), Column(name="episodes", type="int")]
    data = {"env": torch.arange(n), "seed": [protocol.seed] * n}
    data |= {k: M.masked_time_mean(per_step[k]) for k in keys}
    data["loss_temporal"] = M.masked_time_mean(temporal, pair_valid)
    data |= {"terminated": terminated, "episodes": 1 + done[:-1].sum(0)}
    episodes = Table.from_columns(cols, data)
    samples = steps * n
    stages = Table.from_columns(
        [Column(name="stage", type="int"), Column(name="perplexity", type="float"),
         Column(name="usage", type="float"), Column(name="residual_norm", type="float"),
         Column(name="code_norm", type="float")],
        {"stage": torch.arange(1, Ms + 1), "perplexity": M.code_perplexity(indices, hmp.spec.rvq.codes),
         "usage": M.code_usage(indices, hmp.spec.rvq.codes), "residual_norm": res_norm / samples,
         "code_norm": code_norm / samples},
    )  # fmt: skip
    return episodes, stages


def _ablation_rollouts(hmp: HMP, sim: Sim, protocol: ProtocolSpec) -> Table:
    rows: dict[str, list] = {"env": [], "ablation": [], "fell": [], "survived_s": []}
    for ablation in ABLATIONS:
        env, task = tracking_env(sim, protocol, hmp.spec.history.length, terminate=False)
        steps, n = round(protocol.duration_s / env.dt), env.num_envs
        fallen = torch.zeros(steps, n, dtype=torch.bool, device=env.device)
        obs = env.get_observations()
        for t in range(steps):
            a = hmp.forward_train(obs["proprio"], obs["history"], obs["command"], ablation=ablation).action
            obs, _, _, _ = env.step(a)
            torso_quat = task.last_scored[1][:, task.anchor_in_tracked]  # after the step, before any reset
            fallen[t] = M.is_fallen(M.tilt_rad(quat_w=torso_quat))
        rows["env"] += list(range(n))
        rows["ablation"] += [ablation] * n
        rows["fell"] += fallen.any(0).tolist()
        rows["survived_s"] += (M.valid_until_fall(fallen).sum(0).float() * env.dt).tolist()
    return Table.from_columns(
        [Column(name="env", type="int"), Column(name="ablation", type="str"), Column(name="fell", type="bool"),
         Column(name="survived_s", type="float", unit="s")],
        rows,
    )  # fmt: skip
