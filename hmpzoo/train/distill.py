"""Phase 2: distil the frozen motion-imitation expert into an HMP student (paper Sec. III-B), resumable.

Each iteration reads top to bottom:

1. collect: the frozen expert acts in the tracking env for `rollout_steps` steps (no gradient);
   the env is stepped with the EXPERT's action (on-policy for the expert, as in the paper) and
   the rollout stores p (T, N, 93), history (T, N, H, 93), m (T, N, 64), a_exp (T, N, 29) and
   done (T, N) (true where the episode ended at that step);
2. losses: for `epochs` passes, the envs are split into `minibatches` (whole T-step sequences, so
   that the temporal term sees consecutive steps), the student runs `HMP.forward_train` on the
   T * n samples flattened time-major, and `distill_loss_from_output` gives
   L = la La + lm(it) Lm + lr mu_t Lr + lq Lq (mu_t = 0 across an episode boundary);
3. step: Adam on the student's parameters (codebooks are EMA buffers, updated by the forward);
4. log: one CSV row (`distill_log.csv`: losses, lambda_m, |y|, |y_hat|, |y - y_hat|, per-stage
   batch perplexity and code usage), a rich progress line, and every `save_interval` iterations
   (and at the end or when `max_minutes` runs out) the training state (student + optimizer,
   `hmpzoo.train.state`, atomic) and the inference checkpoint `run_dir/hmp` (`HMP.save_pretrained`);
5. evaluate (with the spec's `evaluation:`): every `interval` iterations that checkpoint is scored on the
   protocol (`hmpzoo.train.evaluation`).

The run folder also holds `expert/`, a byte copy of the expert checkpoint distilled from (the
codebook protocol finds it there: `hmpzoo.eval.policies.HMPCheckpoint`), `spec.json` and
`summary.json` (losses averaged over the last `converged_window` iterations: the paper's
"converged training losses").

Under torchrun (`hmpzoo.distributed`) each rank rolls the expert out in its own `num_envs / N` envs (seed
+ rank, env and torch); the student starts from rank 0's weights and codebooks, its gradients are averaged
over the ranks, and the RVQ and the observation normalisers run `synchronized` (rank 0's quantizer-dropout
depth; EMA counts and sums and the normalisers' batch moments over all ranks' batches; rank 0's code
(re)initialisations), so the students stay bitwise identical. Logged
losses and norms are means over the ranks; perplexity and usage are those of the global batch. Only
rank 0 writes the run folder; every rank loads the training state on resume.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from hmpzoo import distributed
from hmpzoo.cli.errors import UserError
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.models.expert import ExpertPolicy
from hmpzoo.models.hmp import HMP
from hmpzoo.models.normalizer import RunningNorm
from hmpzoo.models.rvq import ResidualVQ
from hmpzoo.motion.library import MotionLibrary
from hmpzoo.sim import make_sim
from hmpzoo.tasks.tracking import TrackingTask
from hmpzoo.train.csv_log import CsvLog
from hmpzoo.train.distill_config import DistillSpec
from hmpzoo.train.distill_loss import distill_loss_from_output, magnitude_weight
from hmpzoo.train.evaluation import EVAL_LOG, evaluate_and_log, load_evaluation, missing_evaluation
from hmpzoo.train.ppo import ChunkSummary, _progress, code_state, warm_up
from hmpzoo.train.state import has_training_state, load_training_state, save_training_state, saved_iteration
from hmpzoo.utils.devices import device_name
from hmpzoo.utils.files import atomic_write_bytes
from hmpzoo.zoo.checkpoint import CONFIG_NAME, WEIGHTS_NAME
from hmpzoo.zoo.refs import checkpoint_hashes, resolve

LOG_FILE, HMP_DIR, EXPERT_DIR, SUMMARY_FILE = "distill_log.csv", "hmp", "expert", "summary.json"


@dataclass
class Rollout:
    """T consecutive steps of N envs under the expert, time-major."""

    p: Tensor  # (T, N, 93) noisy proprioception p_t
    hist: Tensor  # (T, N, H, 93) p_{t-H..t-1}, oldest first
    m: Tensor  # (T, N, 64) motion command m_t
    a_exp: Tensor  # (T, N, 29) expert action
    done: Tensor  # (T, N) bool: the episode ended at this step (the next sample starts a new one)


# ----------------------------------------------------------------------------- setup


def build_env(spec: DistillSpec) -> LocomotionEnv:
    """The tracking env of the spec (robot, backend, motions, randomization, noise), history of the HMP's length.

    Under torchrun: this rank's env (`distributed.shard_run_spec`: num_envs / N, its device, seed + rank).
    """
    spec = distributed.shard_run_spec(spec)
    sim = make_sim(spec.robot, spec.sim)
    library = MotionLibrary.from_spec(spec.task.motions, sim.robot, device=sim.device, sampling=spec.task.sampling)
    return LocomotionEnv(sim, TrackingTask(spec.task, library), spec.randomization, spec.noise, seed=spec.seed,
                         history_length=spec.hmp.history.length, per_env_streams=False)  # fmt: skip


def load_expert(spec: DistillSpec, folder: Path, device: torch.device | str) -> tuple[ExpertPolicy, dict[str, str]]:
    """The frozen expert from its resolved folder (no grad, eval mode) and {file: sha256}; checks it fits the HMP."""
    expert = ExpertPolicy.from_pretrained(folder, device).requires_grad_(False).eval()
    h = spec.hmp
    want = {"obs": h.obs_dim, "command": h.motion_dim, "action": h.action_dim, "history": h.history.length}
    have = {"obs": expert.obs_dim, "command": expert.command_dim, "action": expert.action_dim,
            "history": expert.spec.history.length}  # fmt: skip
    if want != have:
        bad = ", ".join(f"{k} {have[k]} (hmp: {want[k]})" for k in want if want[k] != have[k])
        raise UserError(f"expert {spec.expert} does not fit the HMP spec: {bad}")
    return expert, checkpoint_hashes(folder)


def _copy_expert(src: Path, dst: Path, hashes: dict[str, str]) -> None:
    """Byte copy of the expert's two checkpoint files into dst (atomic per file); skipped if already equal."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in (CONFIG_NAME, WEIGHTS_NAME):
        if (dst / name).is_file() and checkpoint_hashes(dst).get(name) == hashes[name]:
            continue
        atomic_write_bytes(dst / name, (src / name).read_bytes())


# ----------------------------------------------------------------------------- collect, learn


@torch.no_grad()
def collect(env: LocomotionEnv, expert: ExpertPolicy, steps: int) -> tuple[Rollout, list[dict]]:
    """Roll the expert out for `steps` steps from the env's current state; (rollout, episode logs).

    No gradient (and not inference mode: the stored tensors feed the student's autograd graph).
    """
    obs = env.get_observations()
    T, N = steps, env.num_envs
    p, hist, m = obs["proprio"], obs["history"], obs["command"]
    buf = Rollout(
        p=p.new_empty(T, *p.shape),
        hist=hist.new_empty(T, *hist.shape),
        m=m.new_empty(T, *m.shape),
        a_exp=p.new_empty(T, N, env.num_actions),
        done=torch.zeros(T, N, dtype=torch.bool, device=p.device),
    )
    logs = []
    for t in range(T):
        buf.p[t].copy_(obs["proprio"])
        buf.hist[t].copy_(obs["history"])
        buf.m[t].copy_(obs["command"])
        a = expert(obs["proprio"], obs["history"], obs["command"])
        buf.a_exp[t].copy_(a)
        obs, _, done, extras = env.step(a)
        buf.done[t].copy_(done)
        if extras["log"]:
            logs.append(extras["log"])
    return buf, logs


def make_optimizer(hmp: HMP, spec: DistillSpec) -> torch.optim.Adam:
    """Adam over the student's parameters; fused into one kernel a step on CUDA (the same update)."""
    on_cuda = next(hmp.parameters()).device.type == "cuda"
    return torch.optim.Adam(hmp.parameters(), lr=spec.learning_rate, fused=on_cuda or None)


def learn(hmp: HMP, opt: torch.optim.Optimizer, batch: Rollout, iteration: int, spec: DistillSpec) -> dict[str, float]:
    """`epochs` x `minibatches` student updates on one rollout; means of the logged quantities.

    Minibatches split the N envs and keep all T steps of each. Per-stage perplexity and usage are
    those of each update's batch (T * n samples), averaged over the updates in which the stage was
    active (quantizer dropout); NaN for a stage active in none.
    """
    T, N = batch.done.shape
    M = spec.hmp.rvq.stages
    rec: dict[str, list[Tensor]] = {}
    ppl, use = [], []
    for _ in range(spec.epochs):
        for idx in torch.randperm(N, device=batch.p.device).tensor_split(spec.minibatches):
            n = idx.numel()
            if n == 0:
                continue

            def flat(x: Tensor, idx=idx, n=n) -> Tensor:
                return x[:, idx].reshape(T * n, *x.shape[2:])

            out = hmp.forward_train(flat(batch.p), flat(batch.hist), flat(batch.m))
            losses = distill_loss_from_output(out, batch.a_exp[:, idx], batch.done[:, idx], iteration=iteration,
                                              spec=spec.loss)  # fmt: skip
            opt.zero_grad(set_to_none=True)
            losses.total.backward()
            distributed.all_reduce_gradients_(hmp.parameters())  # the mean over the ranks (no-op alone)
            if spec.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(hmp.parameters(), spec.max_grad_norm)
            opt.step()
            q = out.rvq
            for k, v in (("loss_total", losses.total), ("loss_action", losses.action),
                         ("loss_magnitude", losses.magnitude), ("loss_temporal", losses.temporal),
                         ("loss_commit", losses.commit), ("y_norm", q.residual_norms[0]),
                         ("yhat_norm", out.yhat.detach().norm(dim=-1).mean()),
                         ("quant_error", q.residual_norms[q.depth]),
                         ("depth", q.residual_norms.new_tensor(float(q.depth))),
                         ("revived", q.revived.sum().float())):  # fmt: skip
                rec.setdefault(k, []).append(v.detach().float().reshape(()))
            ppl.append(q.perplexity.detach())
            use.append(q.usage.detach())
    means = distributed.all_reduce_mean_(torch.stack([torch.stack(v).mean() for v in rec.values()])).tolist()
    stats = dict(zip(rec, means, strict=True))
    stats["revived"] = stats["revived"] * len(rec["revived"])  # a sum, not a mean
    ppl_s, use_s = torch.stack(ppl).nanmean(0).cpu(), torch.stack(use).nanmean(0).cpu()
    stats["lambda_m"] = magnitude_weight(iteration, spec.loss)
    stats["perplexity_mean"] = float(ppl_s.nanmean())
    stats["usage_mean"] = float(use_s.nanmean())
    for i in range(M):
        stats[f"perplexity_{i + 1}"] = float(ppl_s[i])
    for i in range(M):
        stats[f"usage_{i + 1}"] = float(use_s[i])
    return stats


# ----------------------------------------------------------------------------- the loop


def distill(spec: DistillSpec, *, resume: bool = False, max_minutes: float | None = None,
            iterations: int | None = None, quiet: bool = False) -> ChunkSummary:  # fmt: skip
    """Distil (or continue) the run `spec.out_dir / spec.name`; stop at spec.iterations or the time budget."""
    run_dir = spec.out_dir / spec.name
    if has_training_state(run_dir) and not resume:
        raise UserError(f"{run_dir} already holds a training state: pass --resume, or another name")
    distributed.init(distributed.rank_device(spec.sim))
    world, main = distributed.world_size(), distributed.is_main()
    local_envs = distributed.shard_num_envs(spec.sim.num_envs)
    if spec.minibatches > local_envs:
        each = f" ({local_envs} on each of {world} ranks)" if world > 1 else ""
        raise UserError(f"minibatches ({spec.minibatches}) must not exceed sim.num_envs ({spec.sim.num_envs}){each}")
    expert_folder = resolve(spec.expert)  # before anything is built or written
    protocol = load_evaluation(spec.evaluation, "hmp")
    start_it = saved_iteration(run_dir) if resume else 0
    chunk = spec.model_copy(update={"seed": spec.seed + start_it})  # each chunk draws fresh random streams
    torch.manual_seed(distributed.rank_seed(chunk.seed))
    env = build_env(chunk)
    env.desynchronize_timeouts()
    device = torch.device(env.device)
    expert, expert_sha = load_expert(spec, expert_folder, device)
    run_dir.mkdir(parents=True, exist_ok=True)  # the env and the expert load: the run can start
    hmp = HMP(spec.hmp).to(device).train()
    for mod in hmp.modules():  # codebooks and normalisers: statistics of all ranks' batches (module docstring)
        if isinstance(mod, (ResidualVQ, RunningNorm)):
            mod.synchronized = world > 1
    opt = make_optimizer(hmp, spec)
    not_restored: tuple[str, ...] = ()
    if start_it > 0:
        meta = load_training_state(run_dir, {"student": hmp, "env": env}, opt, optional=("env",))
        not_restored = tuple(meta["not_restored"])
        if meta.get("expert_sha256") != expert_sha[WEIGHTS_NAME]:
            raise UserError(f"{run_dir} was distilled from another expert than {spec.expert} (weights differ)")
    distributed.broadcast_module_(hmp)  # rank 0's student (fresh or resumed) on every rank
    if main:
        (run_dir / "spec.json").write_text(spec.model_dump_json(indent=2))
        _copy_expert(expert_folder, run_dir / EXPERT_DIR, expert_sha)

    end_it = min(spec.iterations, start_it + iterations) if iterations else spec.iterations
    deadline = time.monotonic() + 60 * max_minutes if max_minutes else None
    steps = spec.rollout_steps * env.num_envs * world  # all ranks' env steps an iteration
    t0, it, saved = time.monotonic(), start_it, start_it
    log = CsvLog(run_dir / LOG_FILE) if main else None
    eval_log = CsvLog(run_dir / EVAL_LOG) if main else None
    eval_s = 0.0  # wall time of the evaluations, left out of the chunk's throughput
    if protocol is not None and missing_evaluation(run_dir, start_it, spec.evaluation):  # cut off while it scored
        eval_s += evaluate_and_log(run_dir, run_dir / HMP_DIR, start_it, protocol, spec, eval_log)
    warmup = 0
    if start_it > 0 and it < end_it:
        warmup = warm_up(env, lambda o: expert(o["proprio"], o["history"], o["command"]), spec.resume_warmup_s)
    with _progress(quiet or not main) as progress:
        bar = progress.add_task("distill", total=end_it, completed=start_it, info="")
        while it < end_it and not distributed.agree(deadline is not None and time.monotonic() >= deadline):
            tc = time.monotonic()
            batch, episode_logs = collect(env, expert, spec.rollout_steps)
            tl = time.monotonic()
            stats = learn(hmp, opt, batch, it, spec)
            tu = time.monotonic()
            it += 1
            evaluate = protocol is not None and it % spec.evaluation.interval == 0
            lengths = [float(d["Episode/length_s"]) for d in episode_logs if "Episode/length_s" in d]
            lengths = [x for rank_lengths in (distributed.gather_objects(lengths) or []) for x in rank_lengths]
            if main:
                row = {"iteration": it, "collect_s": round(tl - tc, 4), "learn_s": round(tu - tl, 4),
                       "steps_per_s": round(steps / max(tu - tc, 1e-9), 1), **stats,
                       "episode_length_s": sum(lengths) / len(lengths) if lengths else float("nan"),
                       "device": device_name(device)}  # fmt: skip
                log.write(row)
                progress.update(bar, completed=it, info=_info(row, spec.hmp.rvq.stages))
                if it % spec.save_interval == 0 or it == end_it or evaluate:
                    _save(run_dir, hmp, opt, it, env, spec, expert_sha)
                    saved = it
            if evaluate:  # the HMP just saved (reference encoder + decoder)
                eval_s += evaluate_and_log(run_dir, run_dir / HMP_DIR, it, protocol, spec, eval_log)
    if main and saved != it:
        _save(run_dir, hmp, opt, it, env, spec, expert_sha)
    wall = time.monotonic() - t0
    digest = distributed.state_sha256({"student": hmp})
    distributed.check_same(digest, "HMP students (weights and codebooks)")  # and the saves are complete
    env.sim.close()
    rate = (it - start_it) * steps / max(wall - eval_s, 1e-9)
    return ChunkSummary(run_dir, start_it, it, wall, rate, digest, not_restored, warmup)


def _info(row: dict, stages: int) -> str:
    """The progress line: losses, per-stage batch perplexity and code usage (%)."""
    ppl = "/".join("-" if math.isnan(row[f"perplexity_{i}"]) else f"{row[f'perplexity_{i}']:.0f}"
                   for i in range(1, stages + 1))  # fmt: skip
    use = "/".join("-" if math.isnan(row[f"usage_{i}"]) else f"{100 * row[f'usage_{i}']:.0f}"
                   for i in range(1, stages + 1))  # fmt: skip
    return (f"La {row['loss_action']:.2e} Lm {row['loss_magnitude']:.2e} Lr {row['loss_temporal']:.2e} "
            f"Lq {row['loss_commit']:.2e} (lm {row['lambda_m']:.2f})  ppl {ppl}  use% {use}  "
            f"{row['steps_per_s']:,.0f} steps/s")  # fmt: skip


def _save(run_dir: Path, hmp: HMP, opt: torch.optim.Optimizer, it: int, env: LocomotionEnv, spec: DistillSpec,
          expert_sha: dict[str, str]) -> None:  # fmt: skip
    """Training state (student + Adam), the HMP checkpoint run_dir/hmp, and summary.json."""
    meta = {"iteration": it, "learning_rate": spec.learning_rate, "num_envs": spec.sim.num_envs, "spec": spec.name,
            "expert": spec.expert, "expert_sha256": expert_sha[WEIGHTS_NAME],
            "device": device_name(torch.device(env.device)), **code_state()}  # fmt: skip
    save_training_state(run_dir, {"student": hmp, "env": env}, opt, meta)
    hmp.save_pretrained(run_dir / HMP_DIR)
    write_summary(run_dir, spec.converged_window)


SUMMARY_KEYS = ("loss_total", "loss_action", "loss_magnitude", "loss_temporal", "loss_commit", "y_norm",
                "yhat_norm", "quant_error", "perplexity_mean", "usage_mean")  # fmt: skip


def write_summary(run_dir: Path, window: int) -> dict:
    """summary.json: the log's last `window` iterations averaged (NaNs left out), atomically; returns it."""
    with open(run_dir / LOG_FILE, newline="") as f:
        rows = list(csv.DictReader(f))
    last = rows[-window:]
    out: dict = {"iterations": [int(last[0]["iteration"]), int(last[-1]["iteration"])] if last else None,
                 "window": len(last)}  # fmt: skip
    for k in SUMMARY_KEYS:
        vals = [float(r[k]) for r in last if r.get(k) not in (None, "") and not math.isnan(float(r[k]))]
        out[k] = sum(vals) / len(vals) if vals else None
    atomic_write_bytes(run_dir / SUMMARY_FILE, json.dumps(out, indent=2).encode())
    return out
