"""CPU smoke runs of the phase-3 task policies: the task reward rises, resume continues, exports evaluate.

The code policies act through a tiny HMP built so that code choice matters, and a few PPO iterations can show
it: z_prop = 0 and a decoder that ignores [p, eta], so a = D(sum of the chosen codes); code 0 of each stage is
the zero vector, so choosing it at every stage gives a = 0 (the nominal-pose PD hold), while the other code
(K = 2) is a random vector whose action shakes the robot (it falls in about 0.3 s instead of 1 s and pays the
action-rate penalty). A code policy that learns to pick code 0 earns more task reward: fewer falls a second
(velocity, navigation), less action-rate penalty (recovery, where falls are not terminal). Deterministic on the
C MuJoCo backend with one thread and fixed seeds; the margins were checked over several seeds.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from hmpzoo.cli.errors import UserError
from hmpzoo.eval.policies import CodePolicyCheckpoint, JointPolicyCheckpoint, load_policy
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.runner import run_protocol
from hmpzoo.models.config import HistoryEncoderSpec, HMPSpec, RVQSpec
from hmpzoo.models.hmp import HMP
from hmpzoo.specs.loader import SpecError, load_spec
from hmpzoo.specs.run import RunSpec
from hmpzoo.tasks.specs import load_task_spec
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.ppo import LOG_FILE, POLICY_DIR, train

ROOT = Path(__file__).resolve().parents[2]
ITERATIONS = 12
# Required rise of the mean rollout reward (last 3 iterations vs first 3). Measured here (seed 1): velocity
# -0.643 -> -0.233, navigation -0.647 -> -0.176, recovery -0.0020 -> +0.0030; with the learning rate at 0 the
# same runs give -0.669 -> -0.696, -0.677 -> -0.674 and -0.0021 -> -0.0061.
MIN_RISE = {"velocity": 0.1, "navigation": 0.1, "recovery": 0.002}


def tiny_hmp(folder: Path, code_scale: float = 1.5, seed: int = 0) -> Path:
    """The smoke-test HMP of the module docstring (M = 2, K = 2, d = 8), saved to `folder`."""
    torch.manual_seed(seed)
    spec = HMPSpec(latent_dim=8, history=HistoryEncoderSpec(channels=(8,), out_dim=8), ref_hidden=(16,),
                   prop_hidden=(16,), decoder_hidden=(32,), rvq=RVQSpec(stages=2, codes=2, dim=8))  # fmt: skip
    hmp = HMP(spec)
    with torch.no_grad():
        last = [m for m in hmp.prop_encoder if isinstance(m, torch.nn.Linear)][-1]
        last.weight.zero_(), last.bias.zero_()  # z_prop = 0
        first = hmp.decoder.hidden[0]
        first.weight[:, spec.latent_dim :] = 0.0  # the decoder ignores [p, eta] ...
        first.bias.zero_(), hmp.decoder.out.bias.zero_()  # ... and maps z = 0 to a = 0
        hmp.decoder.out.weight.mul_(10.0)
        hmp.rvq.embed.normal_().mul_(code_scale)
        hmp.rvq.embed[:, 0] = 0.0  # code 0 of every stage: nothing
    hmp.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def hmp_dir(tmp_path_factory) -> Path:
    return tiny_hmp(tmp_path_factory.mktemp("tiny_hmp"))


def _spec(task: str, out: Path, hmp: Path, iterations: int = ITERATIONS, extra: tuple[str, ...] = ()) -> TrainSpec:
    return load_spec(TrainSpec, ROOT / f"specs/train/{task}_smoke_cpu.yaml",
                     [f"out_dir={out}", f"iterations={iterations}", "sim.num_envs=32", "sim.threads=1",
                      "resume_warmup_s=0.1", f"policy.hmp={hmp}", "policy.estimator=rotation", "policy.active_depth=2",
                      "policy.hidden_dims=[32, 32]", "policy.critic_dims=[32, 32]", *extra])  # fmt: skip


def _rows(run: Path) -> list[dict]:
    with open(run / LOG_FILE, newline="") as f:
        return list(csv.DictReader(f))


def _rises(rows: list[dict]) -> tuple[float, float]:
    r = [float(x["rollout_reward"]) for x in rows]
    assert all(map(torch.isfinite, torch.tensor(r))), r
    return sum(r[:3]) / 3, sum(r[-3:]) / 3


@pytest.fixture(scope="module")
def velocity_run(tmp_path_factory, hmp_dir: Path) -> Path:
    out = tmp_path_factory.mktemp("runs")
    s = train(_spec("velocity", out, hmp_dir), quiet=True)
    assert (s.first_iteration, s.last_iteration) == (0, ITERATIONS)
    return s.run_dir


def test_velocity_reward_rises_with_curriculum(velocity_run: Path) -> None:
    rows = _rows(velocity_run)
    first, last = _rises(rows)
    assert last - first > MIN_RISE["velocity"], (first, last)
    # the curriculum hook ran at the start of every iteration: level = iteration / curriculum_iterations
    levels = [float(r["curriculum_level"]) for r in rows]
    assert levels == pytest.approx([i / 1500 for i in range(ITERATIONS)], rel=1e-5)  # the CSV keeps 6 digits
    # the policy commits: mean stage perplexity (2 = uniform over K = 2) falls
    assert float(rows[-1]["action_std"]) < float(rows[0]["action_std"]) <= 2.0


@pytest.mark.parametrize("task", ["navigation", "recovery"])
def test_task_reward_rises(task: str, tmp_path: Path, hmp_dir: Path) -> None:
    s = train(_spec(task, tmp_path, hmp_dir), quiet=True)
    first, last = _rises(_rows(s.run_dir))
    assert last - first > MIN_RISE[task], (task, first, last)


def test_resume_continues_and_refuses_another_hmp(velocity_run: Path, hmp_dir: Path, tmp_path: Path) -> None:
    out = velocity_run.parent
    s = train(_spec("velocity", out, hmp_dir, ITERATIONS + 2), resume=True, quiet=True)
    assert (s.first_iteration, s.last_iteration) == (ITERATIONS, ITERATIONS + 2)
    assert s.not_restored == ()  # the velocity task keeps no state: nothing to report
    rows = _rows(velocity_run)
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 3))
    assert float(rows[-1]["curriculum_level"]) == pytest.approx((ITERATIONS + 1) / 1500, rel=1e-5)
    other = tiny_hmp(tmp_path / "other", seed=1)
    with pytest.raises(UserError, match="resume with the same HMP"):
        train(_spec("velocity", out, other, ITERATIONS + 3), resume=True, quiet=True)
    with pytest.raises(UserError, match="already holds a training state"):
        train(_spec("velocity", out, hmp_dir, ITERATIONS + 3), quiet=True)


def test_exported_code_policy_is_evaluated_through_its_hmp(velocity_run: Path, hmp_dir: Path) -> None:
    folder = velocity_run / POLICY_DIR
    config = json.loads((folder / "config.json").read_text())
    assert config["model_type"] == "code_policy" and config["active_depth"] == 2
    assert config["hmp"]["source"] == str(hmp_dir) and config["contract"]["training"]["task"] == "velocity"
    assert (folder / "hmp/model.safetensors").read_bytes() == (hmp_dir / "model.safetensors").read_bytes()
    policy = load_policy(str(folder))
    assert isinstance(policy, CodePolicyCheckpoint) and set(policy.checkpoints) == {
        "policy/model.safetensors", "policy/hmp/model.safetensors"}  # fmt: skip
    protocol = load_spec(ProtocolSpec, ROOT / "specs/protocols/velocity_tracking_cpu64.yaml",
                         ["num_envs=4", "duration_s=1.0"])  # fmt: skip
    run = RunSpec.model_validate({"sim": {"backend": "mujoco", "device": "cpu", "threads": 1}})
    result = run_protocol(protocol, policy, run)
    assert len(result.tables["episodes"].rows) == 4


def test_joint_baseline_trains_and_exports(tmp_path: Path) -> None:
    spec = load_spec(TrainSpec, ROOT / "specs/train/velocity_joint_smoke_cpu.yaml",
                     [f"out_dir={tmp_path}", "iterations=2", "sim.num_envs=16", "sim.threads=1",
                      "policy.hidden_dims=[32, 32]", "policy.critic_dims=[32]",
                      "policy.history={channels: [8], out_dim: 8}"])  # fmt: skip
    s = train(spec, quiet=True)
    assert s.last_iteration == 2 and all(map(torch.isfinite, torch.tensor(_rises(_rows(s.run_dir)))))
    policy = load_policy(str(s.run_dir / POLICY_DIR))
    assert isinstance(policy, JointPolicyCheckpoint)
    assert (
        policy.model.config()["model_type"] == "joint_policy" and policy.model.contract["training"]["policy"] == "joint"
    )
    obs = {"proprio": torch.randn(3, 93), "history": torch.randn(3, 10, 93), "command": torch.randn(3, 3)}
    assert policy.model(obs["proprio"], obs["history"], obs["command"]).shape == (3, 29)


def test_train_specs_use_the_task_specs_and_the_paper_settings() -> None:
    expected = {"velocity": 4500, "navigation": 5500, "recovery": 9000}
    for task, its in expected.items():
        s = load_spec(TrainSpec, ROOT / f"specs/train/{task}_rt_d8.yaml")
        assert s.task == load_task_spec(ROOT / f"specs/tasks/{task}.yaml"), task
        assert (s.iterations, s.sim.num_envs, s.sim.backend, s.policy.active_depth) == (its, 4096, "warp", 8)
        assert (s.policy.hmp, s.policy.estimator) == ("runs/hmp_rt/hmp", "rotation")
    for d in (1, 2, 3, 5, 8):
        s = load_spec(TrainSpec, ROOT / f"specs/train/velocity_rt_d{d}.yaml")
        assert (s.policy.active_depth, s.name) == (d, f"velocity_rt_d{d}")
    ste = load_spec(TrainSpec, ROOT / "specs/train/velocity_ste_d8.yaml")
    assert (ste.policy.hmp, ste.policy.estimator, ste.policy.active_depth) == ("runs/hmp_ste/hmp", "ste", 8)
    joint = load_spec(TrainSpec, ROOT / "specs/train/velocity_joint_baseline.yaml")
    rt = load_spec(TrainSpec, ROOT / "specs/train/velocity_rt_d8.yaml")
    assert joint.policy.type == "joint" and joint.model_dump(exclude={"name", "policy"}) == rt.model_dump(
        exclude={"name", "policy"})  # fmt: skip
    with pytest.raises(UserError, match="base to extend"):
        train(load_spec(TrainSpec, ROOT / "specs/train/velocity_base.yaml"))
    with pytest.raises(SpecError, match="a tracking task trains the expert"):
        load_spec(TrainSpec, ROOT / "specs/train/expert_smoke_cpu.yaml", ["policy.type=joint"])
    with pytest.raises(SpecError, match="type: code or type: joint, not expert"):
        load_spec(TrainSpec, ROOT / "specs/train/velocity_rt_d8.yaml", ["policy={type: expert}"])


def test_missing_hmp_and_wrong_estimator_are_user_errors(tmp_path: Path, hmp_dir: Path) -> None:
    with pytest.raises(UserError, match="policy.hmp"):
        train(_spec("velocity", tmp_path, tmp_path / "nowhere"), quiet=True)
    with pytest.raises(UserError, match="distilled with estimator 'rotation'"):
        train(_spec("velocity", tmp_path, hmp_dir, extra=("policy.estimator=ste",)), quiet=True)
