"""PPO training with rsl-rl-lib, resumable, in wall-clock chunks: the expert (phase 1) and task policies (phase 3).

What is trained is the spec's `policy`: the motion-imitation expert on tracking, a code policy
(`hmpzoo.models.code_policy`, actions = HMP code indices through `hmpzoo.envs.hmp_action.HMPAction`) or the
joint-space baseline (`hmpzoo.models.joint_policy`) on velocity, navigation or recovery.

The loop reads top to bottom: set the task's curriculum (`task.set_curriculum(iteration)` when the task has
one), collect `num_steps_per_env` steps, compute returns, update, log one CSV row, save the training state and
the inference policy every `save_interval` iterations and at the end, and with the spec's `evaluation:` score
the policy saved every `interval` iterations (`hmpzoo.train.evaluation`). `--resume` continues from the run
folder's training state; `max_minutes` ends the chunk cleanly (with a save) so a GPU lease of a few minutes
can train in pieces. A code policy's run records the sha256 of its HMP and refuses to resume on another.

Under torchrun (`hmpzoo.distributed`) every rank builds its env with `num_envs / N` envs on its own device,
seeded `seed + rank` (env and torch), and rsl-rl's PPO gets the `multi_gpu` configuration: rank 0's actor and
critic are broadcast at the start, gradients and the KL are all-reduced and the learning rate is rank 0's, and
rsl-rl's observation normalizers reduce their statistics over the ranks, so the models stay identical. Every
rank loads the training state on `--resume`; only rank 0 writes the CSV, the progress bar, the training state
and the policy. Rewards and episode terms in the log are over all ranks' envs; steps/s counts all ranks.
"""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rsl_rl.algorithms import PPO
from tensordict import TensorDict
from torch import Tensor

from hmpzoo import distributed
from hmpzoo.envs.build import build_env
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.envs.hmp_action import HMPAction
from hmpzoo.models.code_policy import CodePolicy, actor_config
from hmpzoo.models.expert import ExpertPolicy, deployment_contract
from hmpzoo.models.joint_policy import JointPolicy
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.csv_log import CsvLog
from hmpzoo.train.evaluation import EVAL_LOG, evaluate_and_log, load_evaluation, missing_evaluation
from hmpzoo.train.state import has_training_state, load_training_state, save_training_state, saved_iteration
from hmpzoo.utils.devices import device_name

LOG_FILE, POLICY_DIR = "train_log.csv", "policy"


def rsl_rl_config(spec: TrainSpec, env: LocomotionEnv | None = None) -> dict:
    """The rsl-rl-lib 5.5 runner configuration (actor: ExpertActor or CodeActor, critic: MLP on `critic`).

    A code policy needs the env (its HMPAction names the HMP folder, the active depth and K).
    """
    a, p = spec.algorithm, spec.policy
    if p.type == "code":
        if env is None or not isinstance(env.action, HMPAction):
            raise ValueError("a code policy's configuration needs the env built with its HMPAction")
        act = env.action
        actor = actor_config(p, act.folder, act.active_depth, act.num_codes)
        critic_dims = p.critic_dims
    else:
        es = p.expert_spec()
        actor = {
            "class_name": "hmpzoo.models.expert:ExpertActor",
            "spec": es.model_dump(mode="json"),
            "activation": "elu",
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": es.init_std, "std_type": "scalar"},
        }
        critic_dims = es.critic_dims
    return {
        "num_steps_per_env": a.num_steps_per_env,
        "obs_groups": {"actor": ["proprio", "history", "command"], "critic": ["critic"]},
        "multi_gpu": distributed.multi_gpu_cfg(),  # None for one process
        "algorithm": {
            "class_name": "PPO",
            **a.model_dump(exclude={"num_steps_per_env"}),
        },
        "actor": actor,
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(critic_dims),
            "activation": "elu",
            "obs_normalization": True,
        },
    }


@dataclass
class ChunkSummary:
    run_dir: Path
    first_iteration: int
    last_iteration: int
    wall_s: float
    steps_per_s: float
    state_sha256: str | None = None  # of this rank's trained models (`distributed.state_sha256`), same on all ranks
    not_restored: tuple[str, ...] = ()  # parts a resumed state lacked (written before they were saved): fresh
    warmup_steps: int = 0  # env steps of the resume warm-up (`warm_up`)


@dataclass
class Iteration:
    """What one PPO iteration returns: the next observation and its statistics (rewards are env means)."""

    obs: TensorDict
    last_reward: float  # at the rollout's last step
    rollout_reward: float  # over all its steps
    episode_logs: list[dict]
    losses: dict[str, float]
    collect_s: float
    learn_s: float


def build(spec: TrainSpec) -> tuple[LocomotionEnv, PPO, dict]:
    """The env, rsl-rl's PPO (actor, critic, rollout storage, optimizer) and its configuration for a spec.

    Under torchrun: this rank's env (`distributed.shard_run_spec`: num_envs / N, its device, seed + rank).
    """
    env = build_env(distributed.shard_run_spec(spec))
    cfg = rsl_rl_config(spec, env)
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both models in full
        alg = PPO.construct_algorithm(env.get_observations(), env, cfg, str(env.device))
    return env, alg, cfg


def ppo_iteration(alg: PPO, env: LocomotionEnv, obs: TensorDict, num_steps: int) -> Iteration:
    """Collect `num_steps` steps of every env, compute returns, update; timings synchronise the device."""
    tc = _now(env.device)
    episode_logs: list[dict] = []
    reward_sum = torch.zeros((), device=env.device)
    with torch.inference_mode():
        for _ in range(num_steps):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
            if extras["log"]:
                episode_logs.append(extras["log"])
            reward_sum += rewards.mean()
            last_reward = rewards.mean()
        alg.compute_returns(obs)
    tl = _now(env.device)
    losses = alg.update()
    tu = _now(env.device)
    return Iteration(obs, float(last_reward), float(reward_sum) / num_steps, episode_logs, losses, tl - tc, tu - tl)


def warm_up(env: LocomotionEnv, act: Callable[[TensorDict], Tensor], warmup_s: float | None) -> int:
    """Step every env with `act`'s actions for `warmup_s` of env time (None: one episode length), storing
    and learning nothing; returns the steps taken.

    A resumed chunk starts every env afresh at once; an unbroken run has its envs spread over their
    episodes. One episode length of warm-up restarts every env at least once, in its own time, so the first
    iteration after a resume sees the state distribution (and episode statistics) of an unbroken run.
    """
    steps = round((env.task.episode_length_s if warmup_s is None else warmup_s) / env.dt)
    obs = env.get_observations()
    with torch.no_grad():  # not inference mode: distillation's collection writes into the env's tensors after it
        for _ in range(steps):
            obs, *_ = env.step(act(obs))
    return steps


def _now(device: torch.device | str) -> float:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)
    return time.monotonic()


def train(spec: TrainSpec, *, resume: bool = False, max_minutes: float | None = None,
          iterations: int | None = None, quiet: bool = False) -> ChunkSummary:  # fmt: skip
    """Train (or continue) the run `spec.out_dir / spec.name`; stop at spec.iterations or the time budget."""
    from hmpzoo.cli.errors import UserError

    if spec.is_base:
        raise UserError(f"{spec.name}: a {spec.task.name} spec without `policy:` is a base to extend, not a run "
                        "(add policy: {type: code, hmp: ...} or {type: joint})")  # fmt: skip
    run_dir = spec.out_dir / spec.name
    if not resume and has_training_state(run_dir):
        raise UserError(f"{run_dir} already holds a training state: pass --resume, or another name")
    distributed.init(distributed.rank_device(spec.sim))
    world, main = distributed.world_size(), distributed.is_main()
    distributed.shard_num_envs(spec.sim.num_envs)  # before anything is written
    start_it = saved_iteration(run_dir) if resume else 0
    protocol = load_evaluation(spec.evaluation, "expert" if spec.task.name == "tracking" else spec.task.name)
    chunk = spec.model_copy(update={"seed": spec.seed + start_it})  # each chunk draws fresh random streams
    torch.manual_seed(distributed.rank_seed(chunk.seed))
    env, alg, cfg = build(chunk)  # before anything is written: a spec that cannot run leaves no folder
    run_dir.mkdir(parents=True, exist_ok=True)
    not_restored: tuple[str, ...] = ()
    if start_it > 0:
        meta = load_training_state(run_dir, _stateful(alg, env), alg.optimizer, optional=("env",))
        not_restored = tuple(meta["not_restored"])
        if (saved := meta.get("task_version", 1)) != (now := _task_version(env)):
            raise UserError(f"{run_dir} was trained on version {saved} of the {spec.task.name} task; this hmpzoo "
                            f"computes version {now}: start a new run (another name or out_dir)")  # fmt: skip
        hmp_sha = _hmp_sha256(env)
        if meta.get("hmp_sha256") != hmp_sha:
            raise UserError(f"{run_dir} was trained with HMP {str(meta.get('hmp_sha256'))[:12]}, not "
                            f"{str(hmp_sha)[:12]} ({spec.policy.type} policy): resume with the same HMP")  # fmt: skip
        start_it, alg.learning_rate = meta["iteration"], meta["learning_rate"]
    if world > 1:
        alg.broadcast_parameters()  # rank 0's models (fresh or resumed) on every rank
    if main:
        (run_dir / "spec.json").write_text(spec.model_dump_json(indent=2))

    end_it = min(spec.iterations, start_it + iterations) if iterations else spec.iterations
    deadline = time.monotonic() + 60 * max_minutes if max_minutes else None
    steps = cfg["num_steps_per_env"] * env.num_envs * world  # all ranks' env steps an iteration
    set_curriculum = getattr(env.task, "set_curriculum", None)
    t0, it, total_steps = time.monotonic(), start_it, 0
    log = CsvLog(run_dir / LOG_FILE) if main else None
    eval_log = CsvLog(run_dir / EVAL_LOG) if main else None
    eval_s = 0.0  # wall time of the evaluations, left out of the chunk's throughput
    if protocol is not None and missing_evaluation(run_dir, start_it, spec.evaluation):  # cut off while it scored
        eval_s += evaluate_and_log(run_dir, run_dir / POLICY_DIR, start_it, protocol, spec, eval_log)
    env.desynchronize_timeouts()
    alg.train_mode()
    warmup, saving = 0, True  # saving: the state on disk is this iteration's
    if start_it > 0 and it < end_it:
        if set_curriculum is not None:
            set_curriculum(start_it)  # the warm-up's episodes at the level the run had reached
        warmup = warm_up(env, lambda o: alg.actor(o, stochastic_output=True), spec.resume_warmup_s)
    obs = env.get_observations()
    with _progress(quiet or not main) as progress:
        task = progress.add_task("train", total=end_it, completed=start_it, info="")
        while it < end_it and not distributed.agree(deadline is not None and time.monotonic() >= deadline):
            if set_curriculum is not None:
                set_curriculum(it)
            r = _over_ranks(ppo_iteration(alg, env, obs, cfg["num_steps_per_env"]))
            obs = r.obs
            it += 1
            total_steps += steps
            evaluate = protocol is not None and it % spec.evaluation.interval == 0
            saving = it % spec.save_interval == 0 or it == end_it or evaluate
            if main:
                row = _row(it, r, steps, alg, env)
                log.write(row)
                info = f"reward/step {row['reward']:.4f}  episode {row['episode_length_s']:.1f} s"
                progress.update(task, completed=it, info=f"{info}  {row['steps_per_s']:,.0f} steps/s")
                if saving:
                    _save(run_dir, alg, it, env, spec)
            if evaluate:
                eval_s += evaluate_and_log(run_dir, run_dir / POLICY_DIR, it, protocol, spec, eval_log)
    if main and not saving:
        _save(run_dir, alg, it, env, spec)
    wall = time.monotonic() - t0
    digest = distributed.state_sha256({"actor": alg.actor, "critic": alg.critic})
    distributed.check_same(digest, "actor and critic")  # also: the state on disk is complete before any rank goes on
    env.sim.close()
    rate = total_steps / max(wall - eval_s, 1e-9)
    return ChunkSummary(run_dir, start_it, it, wall, rate, digest, not_restored, warmup)


def _over_ranks(r: Iteration) -> Iteration:
    """One iteration's statistics over all ranks: rewards averaged, episode logs of all ranks (on rank 0).

    The identity for one process. Losses stay this rank's (they are means of this rank's minibatches).
    """
    if distributed.world_size() == 1:
        return r
    rewards = torch.tensor([r.last_reward, r.rollout_reward], dtype=torch.float64, device=r.obs.device)
    distributed.all_reduce_mean_(rewards)  # on the group's device (CUDA under NCCL)
    logs = [{k: float(v) for k, v in d.items()} for d in r.episode_logs]
    gathered = distributed.gather_objects(logs)
    all_logs = [d for rank_logs in gathered for d in rank_logs] if gathered is not None else logs
    return Iteration(r.obs, float(rewards[0]), float(rewards[1]), all_logs, r.losses, r.collect_s, r.learn_s)


def _stateful(alg: PPO, env: LocomotionEnv) -> dict:
    """What the training state holds: actor, critic and the env's own state (the tracking sampler's EMA)."""
    return {"actor": alg.actor, "critic": alg.critic, "env": env}


def code_state() -> dict:
    """What trained this chunk: the hmpzoo commit (and whether the checkout was dirty) and package versions."""
    from hmpzoo.eval.results import git_state, package_versions

    commit, dirty = git_state()
    return {"git_commit": commit, "git_dirty": dirty, "versions": package_versions()}


def _task_version(env: LocomotionEnv) -> int:
    """What the task computes, versioned (`hmpzoo.tasks.tracking.TASK_VERSION`); 1 for tasks never changed."""
    return getattr(env.task, "version", 1)


def _hmp_sha256(env: LocomotionEnv) -> str | None:
    """sha256 of the HMP weights a code policy's env steps through (None for joint-space actions)."""
    if not isinstance(env.action, HMPAction) or env.action.folder is None:
        return None
    from hmpzoo.zoo.refs import checkpoint_hashes

    return checkpoint_hashes(env.action.folder)["model.safetensors"]


def _save(run_dir: Path, alg: PPO, it: int, env: LocomotionEnv, spec: TrainSpec) -> None:
    """The training state, and the inference policy (run_dir/policy: config.json + model.safetensors).

    Expert: `ExpertPolicy`; joint baseline: `JointPolicy`; code policy: `CodePolicy` with a copy of its HMP in
    `policy/hmp/` (see `hmpzoo.models.code_policy`).
    """
    world = distributed.world_size()
    meta = {"iteration": it, "learning_rate": alg.learning_rate, "num_envs": env.num_envs * world,
            "task_version": _task_version(env), "device": device_name(torch.device(env.device)),
            **code_state()}  # fmt: skip
    if world > 1:
        meta["world_size"] = world
    if (sha := _hmp_sha256(env)) is not None:
        meta["hmp_sha256"] = sha
    save_training_state(run_dir, _stateful(alg, env), alg.optimizer, meta)
    p, actor = spec.policy, alg.get_policy()
    contract = deployment_contract(env.sim.robot.hash, env.dt)
    training = {"spec": spec.name, "task": spec.task.name, "policy": p.type, **meta}
    if getattr(spec.task, "motions", None) is not None:
        training["motions"] = str(spec.task.motions)
    contract["training"] = training
    if p.type == "expert":
        ExpertPolicy.from_actor(actor, p.expert_spec(), contract).save_pretrained(run_dir / POLICY_DIR)
        return
    contract["command"] = _COMMANDS[spec.task.name]
    if p.type == "joint":
        JointPolicy.from_actor(actor, p.expert_spec(), contract).save_pretrained(run_dir / POLICY_DIR)
        return
    act = env.action
    contract["action"] = ("code indices k (M) -> a = HMP(p, eta, k) (29, the HMP in hmp/) -> "
                          "joint target = nominal_joint_pos + action_scale * a")  # fmt: skip
    hmp_meta = {"source": p.hmp, "estimator": act.hmp.spec.rvq.estimator}
    CodePolicy.from_actor(actor, hmp_meta, contract).save_pretrained(run_dir / POLICY_DIR, act.folder)


_COMMANDS = {
    "velocity": "c_t (3) = [vx*, vy*, wz*], base frame, m/s and rad/s",
    "recovery": "c_t (3) = [vx*, vy*, wz*], base frame, m/s and rad/s",
    "navigation": "c_t (3) = [goal x, goal y, distance], heading frame, m",
}


def _row(it: int, r: Iteration, steps: int, alg: PPO, env: LocomotionEnv) -> dict:
    """One CSV row. reward: mean over envs at the rollout's last step; rollout_reward: mean over all its steps."""
    row = {
        "iteration": it,
        "collect_s": round(r.collect_s, 4),
        "learn_s": round(r.learn_s, 4),
        "steps_per_s": round(steps / (r.collect_s + r.learn_s), 1),
        "reward": r.last_reward,
        "rollout_reward": r.rollout_reward,
        "learning_rate": alg.learning_rate,
        # Gaussian: mean action std; multi-categorical: mean perplexity of the stages (effective codes in 1..K)
        "action_std": float(alg.get_policy().output_std.detach().mean()),
        "curriculum_level": float(getattr(env.task, "level", float("nan"))),
        "device": device_name(torch.device(env.device)),
        **(env.task.log_stats() if hasattr(env.task, "log_stats") else {}),  # the tracking task's sampler
    }
    keys = sorted({k for d in r.episode_logs for k in d})
    for k in keys:
        vals = [float(d[k]) for d in r.episode_logs if k in d]
        row[k.replace("Episode_Reward/", "r_").replace("Episode/", "")] = sum(vals) / len(vals)
    row.setdefault("length_s", float("nan"))
    row["episode_length_s"] = row.pop("length_s")
    row.update({f"loss_{k}": float(v) for k, v in r.losses.items()})
    return row


def _progress(quiet: bool) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(), TextColumn("{task.fields[info]}"), disable=quiet, transient=False,
    )  # fmt: skip
