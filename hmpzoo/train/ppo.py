"""PPO training of the motion-imitation expert with rsl-rl-lib, resumable, in wall-clock chunks.

The loop reads top to bottom: collect `num_steps_per_env` steps, compute returns, update,
log one CSV row, save the training state every `save_interval` iterations and at the end.
`--resume` continues from the run folder's training state; `max_minutes` ends the chunk
cleanly (with a save) so a GPU lease of a few minutes can train in pieces.
"""

from __future__ import annotations

import contextlib
import csv
import io
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rsl_rl.algorithms import PPO

from hmpzoo.envs.build import build_env
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.models.expert import ExpertPolicy, deployment_contract
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.state import has_training_state, load_training_state, save_training_state

LOG_FILE, POLICY_DIR = "train_log.csv", "policy"


def rsl_rl_config(spec: TrainSpec) -> dict:
    """The rsl-rl-lib 5.5 runner configuration for the expert (actor: ExpertActor, critic: MLP)."""
    a, p = spec.algorithm, spec.policy
    return {
        "num_steps_per_env": a.num_steps_per_env,
        "obs_groups": {"actor": ["proprio", "history", "command"], "critic": ["critic"]},
        "multi_gpu": None,
        "algorithm": {
            "class_name": "PPO",
            **a.model_dump(exclude={"num_steps_per_env"}),
        },
        "actor": {
            "class_name": "hmpzoo.models.expert:ExpertActor",
            "spec": p.model_dump(mode="json"),
            "activation": "elu",
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": p.init_std, "std_type": "scalar"},
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.critic_dims),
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


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def train(spec: TrainSpec, *, resume: bool = False, max_minutes: float | None = None,
          iterations: int | None = None, quiet: bool = False) -> ChunkSummary:  # fmt: skip
    """Train (or continue) the run `spec.out_dir / spec.name`; stop at spec.iterations or the time budget."""
    run_dir = spec.out_dir / spec.name
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(spec.seed)
    env = build_env(spec)
    cfg = rsl_rl_config(spec)
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both models in full
        alg = PPO.construct_algorithm(env.get_observations(), env, cfg, str(env.device))
    start_it = 0
    if resume and has_training_state(run_dir):
        meta = load_training_state(run_dir, {"actor": alg.actor, "critic": alg.critic}, alg.optimizer)
        start_it, alg.learning_rate = meta["iteration"], meta["learning_rate"]
    elif not resume and has_training_state(run_dir):
        from hmpzoo.cli.errors import UserError

        raise UserError(f"{run_dir} already holds a training state: pass --resume, or another name")
    (run_dir / "spec.json").write_text(spec.model_dump_json(indent=2))

    end_it = min(spec.iterations, start_it + iterations) if iterations else spec.iterations
    deadline = time.monotonic() + 60 * max_minutes if max_minutes else None
    steps = cfg["num_steps_per_env"] * env.num_envs
    t0, it, total_steps = time.monotonic(), start_it, 0
    log = _CsvLog(run_dir / LOG_FILE)
    obs = env.get_observations()
    alg.train_mode()
    with _progress(quiet) as progress:
        task = progress.add_task("train", total=end_it, completed=start_it, info="")
        while it < end_it and (deadline is None or time.monotonic() < deadline):
            tc = time.monotonic()
            episode_logs: list[dict] = []
            with torch.inference_mode():
                for _ in range(cfg["num_steps_per_env"]):
                    actions = alg.act(obs)
                    obs, rewards, dones, extras = env.step(actions)
                    alg.process_env_step(obs, rewards, dones, extras)
                    if extras["log"]:
                        episode_logs.append(extras["log"])
                    mean_reward = rewards.mean()
                alg.compute_returns(obs)
            tl = time.monotonic()
            losses = alg.update()
            tu = time.monotonic()
            it += 1
            total_steps += steps
            row = _row(it, tl - tc, tu - tl, steps, mean_reward, episode_logs, losses, alg, env)
            log.write(row)
            info = f"reward/step {row['reward']:.4f}  episode {row['episode_length_s']:.1f} s"
            progress.update(task, completed=it, info=f"{info}  {row['steps_per_s']:,.0f} steps/s")
            if it % spec.save_interval == 0 or it == end_it:
                _save(run_dir, alg, it, env, spec)
    if it % spec.save_interval != 0 and it != end_it:
        _save(run_dir, alg, it, env, spec)
    wall = time.monotonic() - t0
    env.sim.close()
    return ChunkSummary(run_dir, start_it, it, wall, total_steps / max(wall, 1e-9))


def _save(run_dir: Path, alg: PPO, it: int, env: LocomotionEnv, spec: TrainSpec) -> None:
    """The training state, and the inference policy (run_dir/policy: config.json + model.safetensors)."""
    meta = {"iteration": it, "learning_rate": alg.learning_rate, "num_envs": env.num_envs,
            "device": device_name(torch.device(env.device))}  # fmt: skip
    save_training_state(run_dir, {"actor": alg.actor, "critic": alg.critic}, alg.optimizer, meta)
    contract = deployment_contract(env.sim.robot.hash, env.dt)
    contract["training"] = {"spec": spec.name, "motions": str(spec.task.motions), "iteration": it, **meta}
    ExpertPolicy.from_actor(alg.get_policy(), spec.policy, contract).save_pretrained(run_dir / POLICY_DIR)


def _row(it, collect_s, learn_s, steps, mean_reward, episode_logs, losses, alg, env) -> dict:
    row = {
        "iteration": it,
        "collect_s": round(collect_s, 4),
        "learn_s": round(learn_s, 4),
        "steps_per_s": round(steps / (collect_s + learn_s), 1),
        "reward": float(mean_reward),
        "learning_rate": alg.learning_rate,
        "action_std": float(alg.get_policy().output_std.detach().mean()),
        "device": device_name(torch.device(env.device)),
    }
    keys = sorted({k for d in episode_logs for k in d})
    for k in keys:
        vals = [float(d[k]) for d in episode_logs if k in d]
        row[k.replace("Episode_Reward/", "r_").replace("Episode/", "")] = sum(vals) / len(vals)
    row.setdefault("length_s", float("nan"))
    row["episode_length_s"] = row.pop("length_s")
    row.update({f"loss_{k}": float(v) for k, v in losses.items()})
    return row


class _CsvLog:
    """Append rows to a CSV; the columns are fixed by the header of the file (or the first row)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fields: list[str] | None = None
        if path.exists():
            with open(path, newline="") as f:
                self.fields = next(csv.reader(f), None)

    def write(self, row: dict) -> None:
        new = self.fields is None
        self.fields = self.fields or list(row)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore", restval="")
            if new:
                w.writeheader()
            w.writerow(row)


def _progress(quiet: bool) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(), TextColumn("{task.fields[info]}"), disable=quiet, transient=False,
    )  # fmt: skip
