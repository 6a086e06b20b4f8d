"""The HMP action interface and the code policy: same targets as the HMP called directly, masking, frozen HMP,
export round trip with the HMP copy."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from rsl_rl.algorithms import PPO

from hmpzoo.assets import g1
from hmpzoo.assets.config import RobotSpec
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.envs.hmp_action import HMPAction
from hmpzoo.models.code_policy import CodePolicy, actor_config, load_with_hmp
from hmpzoo.models.config import CodePolicySpec, HistoryEncoderSpec, HMPSpec, RVQSpec
from hmpzoo.models.distributions import MASKED_INDEX
from hmpzoo.models.hmp import HMP
from hmpzoo.sim import make_sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.tasks.config import VelocityTaskSpec
from hmpzoo.tasks.velocity import VelocityTask
from hmpzoo.zoo.checkpoint import CheckpointError

M, K, N = 4, 16, 4


def _hmp(seed: int = 0) -> HMP:
    torch.manual_seed(seed)
    spec = HMPSpec(latent_dim=16, history=HistoryEncoderSpec(channels=(8,), out_dim=12), ref_hidden=(32,),
                   prop_hidden=(32,), decoder_hidden=(32, 24), rvq=RVQSpec(stages=M, codes=K, dim=16))  # fmt: skip
    hmp = HMP(spec)
    with torch.no_grad():  # codes and normaliser statistics that are not the defaults, so that both matter
        hmp.rvq.embed.normal_()
        hmp.obs_norm.mean.normal_()
        hmp.obs_norm.var.uniform_(0.5, 2.0)
    return hmp


@pytest.fixture(scope="module")
def hmp_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("hmp")
    _hmp().save_pretrained(d)
    return d


@pytest.fixture(scope="module")
def env_and_action(hmp_dir: Path):
    sim = make_sim(RobotSpec(), SimSpec(num_envs=N, threads=1))
    action = HMPAction.from_pretrained(hmp_dir, active_depth=3)
    env = LocomotionEnv(sim, VelocityTask(VelocityTaskSpec()), RandomizationSpec(), NoiseSpec(), action=action,
                        history_length=10, seed=0)  # fmt: skip
    for _ in range(3):  # a non-trivial history and previous action
        env.step(_codes(seed=_))
    yield env, action
    sim.close()


def _codes(n: int = N, depth: int = 3, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    a = torch.randint(K, (n, M), generator=g).float()
    a[:, depth:] = MASKED_INDEX
    return a


def test_targets_equal_the_hmp_called_directly(env_and_action, hmp_dir: Path) -> None:
    env, action = env_and_action
    reference = HMP.from_pretrained(hmp_dir).eval()  # a separate copy, not the interface's
    obs = env.get_observations()
    codes = _codes(seed=7)
    with torch.no_grad():
        a = reference.act(obs["proprio"], obs["history"], codes.long().clamp(min=0), depth=3)
    nominal, scale = torch.tensor(g1.NOMINAL_JOINT_POS), torch.tensor(g1.ACTION_SCALE)
    targets = action.targets(codes, env)
    assert targets.shape == (N, g1.NUM_JOINTS)
    torch.testing.assert_close(targets, nominal + scale * a, rtol=0, atol=0)
    torch.testing.assert_close(env.joint_action, a, rtol=0, atol=0)
    assert not targets.requires_grad and not any(p.requires_grad for p in action.hmp.parameters())

    # through env.step: the applied joint action is the HMP's, and p_{t+1} reports it as a_prev
    obs, *_ = env.step(codes)
    torch.testing.assert_close(env.joint_action, a, rtol=0, atol=0)
    torch.testing.assert_close(obs["proprio"][:, -g1.NUM_JOINTS :], a, rtol=0, atol=0)


def test_masked_stages_do_not_matter_and_bad_codes_raise(env_and_action) -> None:
    env, action = env_and_action
    obs = env.get_observations()
    codes = _codes(seed=3)
    other = codes.clone()
    other[:, 3:] = 5.0  # beyond M_act = 3: ignored
    p, h = obs["proprio"], obs["history"]
    torch.testing.assert_close(action.decode(codes, p, h), action.decode(other, p, h), rtol=0, atol=0)
    changed = codes.clone()
    changed[:, 2] = (changed[:, 2] + 1) % K  # an active stage: changes the action
    assert not torch.equal(action.decode(codes, p, h), action.decode(changed, p, h))
    bad = codes.clone()
    bad[0, 1] = MASKED_INDEX
    with pytest.raises(ValueError, match="active stages must lie in 0..15"):
        action.decode(bad, p, h)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        action.decode(codes[:, :3], p, h)
    with pytest.raises(ValueError, match="active_depth=5"):
        HMPAction(_hmp(), active_depth=5)


def _ppo(env: LocomotionEnv, hmp_dir: Path, depth: int = 3) -> PPO:
    spec = CodePolicySpec(hmp=str(hmp_dir), active_depth=depth, hidden_dims=(32,), critic_dims=(32,))
    cfg = {
        "num_steps_per_env": 4,
        "obs_groups": {"actor": ["proprio", "history", "command"], "critic": ["critic"]},
        "multi_gpu": None,
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 1},
        "actor": actor_config(spec, hmp_dir, depth, K),
        "critic": {"class_name": "MLPModel", "hidden_dims": [32], "obs_normalization": True},
    }
    return PPO.construct_algorithm(env.get_observations(), env, cfg, "cpu")


def test_code_actor_trains_only_f(env_and_action, hmp_dir: Path) -> None:
    env, _ = env_and_action
    alg = _ppo(env, hmp_dir)
    actor = alg.get_policy()
    hmp_params = {id(p) for p in actor.hmp.parameters()}
    in_optimizer = {id(p) for g in alg.optimizer.param_groups for p in g["params"]}
    assert hmp_params and not hmp_params & in_optimizer
    assert not any(k.startswith(("hmp", "_hmp", "history")) for k in actor.state_dict())
    before = {k: v.clone() for k, v in actor.hmp.state_dict().items()}
    obs = env.get_observations()
    for _ in range(4):
        with torch.inference_mode():
            actions = alg.act(obs)
            assert torch.all(actions[:, 3:] == MASKED_INDEX) and actions.shape == (N, M)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
        with torch.inference_mode():
            alg.compute_returns(obs)
    alg.update()
    for k, v in actor.hmp.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    actor(obs, stochastic_output=True)
    loss = actor.get_output_log_prob(actions.clone()).sum()
    loss.backward()
    assert all(p.grad is None for p in actor.hmp.parameters())
    assert actor.mlp[0].weight.grad is not None and actor.mlp[0].weight.grad.abs().sum() > 0


def test_export_round_trip_with_its_hmp(env_and_action, hmp_dir: Path, tmp_path: Path) -> None:
    env, action = env_and_action
    alg = _ppo(env, hmp_dir)
    actor = alg.get_policy()
    obs = env.get_observations()
    actor.update_normalization(obs)  # statistics that are not the initial ones
    with torch.no_grad():
        for p in actor.mlp.parameters():
            p.normal_(0, 0.3)
    policy = CodePolicy.from_actor(actor, {"source": str(hmp_dir)}, {"robot": "unitree_g1_29dof"})
    policy.save_pretrained(tmp_path / "policy", hmp_dir)
    loaded, loaded_action = load_with_hmp(tmp_path / "policy")
    assert (tmp_path / "policy/hmp/model.safetensors").read_bytes() == (hmp_dir / "model.safetensors").read_bytes()
    assert loaded.active_depth == 3 and loaded_action.active_depth == 3
    with torch.no_grad():
        expected = actor(obs)  # deterministic output: argmax, MASKED_INDEX beyond M_act
        eta = loaded_action.hmp.encode_history(obs["history"])
        got = loaded.indices(obs["proprio"], eta, obs["command"])
    torch.testing.assert_close(got, expected, rtol=0, atol=0)
    assert len(set(got[:, 0].tolist())) > 1 or N == 1  # the weights were not trivial
    torch.testing.assert_close(loaded_action.decode(got, obs["proprio"], obs["history"]),
                               action.decode(expected, obs["proprio"], obs["history"]), rtol=0, atol=0)  # fmt: skip

    other = tmp_path / "other"
    _hmp(seed=1).save_pretrained(other)
    for name in ("config.json", "model.safetensors"):
        (tmp_path / "policy/hmp" / name).write_bytes((other / name).read_bytes())
    with pytest.raises(CheckpointError, match="is not the HMP this policy was trained with"):
        load_with_hmp(tmp_path / "policy")
