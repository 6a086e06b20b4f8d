"""MultiCategoricalDistribution: log-prob, entropy, KL against brute-force references; masking; storage round trip."""

from __future__ import annotations

import math

import pytest
import torch
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict
from torch.distributions import Categorical

from hmpzoo.models.distributions import (
    MASKED_INDEX,
    MultiCategoricalDistribution,
    _pack_fp16,
    _unpack_fp16,
)

MODES = ["log_prob", "log_softmax_fp16", "logits_fp32"]


def _logits(n: int, m: int, k: int, seed: int, scale: float = 2.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(n, m, k, generator=g)


def _brute_log_prob(logits: torch.Tensor, actions: torch.Tensor, m_act: int) -> torch.Tensor:
    """Sum over the active stages of Categorical(logits[:, s]).log_prob(actions[:, s]), loop over stages."""
    total = torch.zeros(logits.shape[0], dtype=torch.float64)
    for s in range(m_act):
        total += Categorical(logits=logits[:, s].double()).log_prob(actions[:, s].long())
    return total


def _brute_entropy(logits: torch.Tensor, m_act: int) -> torch.Tensor:
    return sum(Categorical(logits=logits[:, s].double()).entropy() for s in range(m_act))


def _brute_kl(old: torch.Tensor, new: torch.Tensor, m_act: int) -> torch.Tensor:
    return sum(
        torch.distributions.kl_divergence(
            Categorical(logits=old[:, s].double()), Categorical(logits=new[:, s].double())
        )
        for s in range(m_act)
    )


@pytest.mark.parametrize("m_act", [1, 3, 4])
def test_log_prob_matches_brute_force(m_act: int) -> None:
    torch.manual_seed(0)
    logits = _logits(256, 4, 37, seed=1)
    dist = MultiCategoricalDistribution(4, 37, active_depth=m_act)
    dist.update(logits)
    actions = dist.sample()
    assert actions.dtype == torch.float32 and actions.shape == (256, 4)
    torch.testing.assert_close(
        dist.log_prob(actions).double(), _brute_log_prob(logits, actions, m_act), atol=1e-4, rtol=1e-5
    )


def test_sample_frequencies_follow_the_probabilities() -> None:
    torch.manual_seed(0)
    n, k = 200_000, 5
    stage_logits = torch.tensor([[0.0, 1.0, -1.0, 2.0, 0.5], [3.0, 0.0, 0.0, -2.0, 1.0]])
    dist = MultiCategoricalDistribution(2, k)
    dist.update(stage_logits.expand(n, 2, k))
    actions = dist.sample().long()
    for s in range(2):
        freq = torch.bincount(actions[:, s], minlength=k).double() / n
        probs = torch.softmax(stage_logits[s].double(), dim=-1)
        # 5 standard errors of a binomial proportion
        assert torch.all((freq - probs).abs() < 5 * torch.sqrt(probs * (1 - probs) / n)), (s, freq, probs)


@pytest.mark.parametrize("m_act", [1, 5, 8])
def test_entropy_of_uniform_logits_is_m_act_ln_k(m_act: int) -> None:
    dist = MultiCategoricalDistribution(8, 1024, active_depth=m_act)
    # constant logits, different constant per env and stage: still uniform
    offsets = torch.arange(3.0).view(3, 1, 1) + torch.arange(8.0).view(1, 8, 1)
    dist.update(torch.zeros(3, 8, 1024) + offsets)
    torch.testing.assert_close(dist.entropy, torch.full((3,), m_act * math.log(1024)), atol=1e-4, rtol=0)
    # perplexity a stage: K on active stages, 1 on masked ones
    expected_std = torch.tensor([1024.0] * m_act + [1.0] * (8 - m_act)).expand(3, 8)
    torch.testing.assert_close(dist.std, expected_std, rtol=1e-4, atol=0)


def test_entropy_matches_brute_force() -> None:
    logits = _logits(128, 6, 50, seed=2, scale=4.0)
    dist = MultiCategoricalDistribution(6, 50, active_depth=4)
    dist.update(logits)
    torch.testing.assert_close(dist.entropy.double(), _brute_entropy(logits, 4), atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_kl_of_identical_distributions_is_zero(mode: str) -> None:
    dist = MultiCategoricalDistribution(8, 64, active_depth=6, stored_params=mode)
    dist.update(_logits(100, 8, 64, seed=3))
    dist.log_prob(dist.sample())
    params = dist.params
    kl = dist.kl_divergence(params, params)
    assert kl.shape == (100,)
    assert torch.all(kl.abs() < 1e-6), kl.abs().max()


@pytest.mark.parametrize(("mode", "atol"), [("logits_fp32", 1e-5), ("log_softmax_fp16", 2e-3)])
def test_exact_kl_matches_brute_force(mode: str, atol: float) -> None:
    old, new = _logits(200, 5, 40, seed=4), _logits(200, 5, 40, seed=5)
    dist = MultiCategoricalDistribution(5, 40, active_depth=3, stored_params=mode)
    dist.update(old)
    old_params = dist.params
    dist.update(new)
    new_params = dist.params
    ref = _brute_kl(old, new, 3)
    kl = dist.kl_divergence(old_params, new_params).double()
    torch.testing.assert_close(kl, ref, atol=atol * max(1.0, ref.abs().max().item()), rtol=1e-3)
    assert torch.all(kl >= 0)


def test_fp16_kl_is_accurate_at_ppo_scale() -> None:
    """At KL ~ desired_kl = 0.01 over 8 x 1024 codes the fp16 storage error is far below the KL itself."""
    old = _logits(64, 8, 1024, seed=6, scale=1.0)
    new = old + 0.035 * _logits(64, 8, 1024, seed=7, scale=1.0)
    dist = MultiCategoricalDistribution(8, 1024, stored_params="log_softmax_fp16")
    dist.update(old)
    p_old = dist.params
    dist.update(new)
    kl = dist.kl_divergence(p_old, dist.params).double()
    ref = _brute_kl(old, new, 8)
    assert 0.003 < ref.mean() < 0.03, ref.mean()
    assert (kl.mean() - ref.mean()).abs() < 0.02 * ref.mean()


def test_sampled_kl_estimator_is_unbiased() -> None:
    """k3 estimate averaged over actions drawn from the old policy converges to the exact joint KL."""
    torch.manual_seed(0)
    n, m, k = 200_000, 3, 16
    old, new = _logits(1, m, k, seed=8, scale=1.0), _logits(1, m, k, seed=9, scale=1.0)
    old, new = 0.5 * old, 0.5 * old + 0.3 * new  # moderate KL (~0.1)
    dist = MultiCategoricalDistribution(m, k, active_depth=2)
    dist.update(old.expand(n, m, k))
    actions = dist.sample()
    dist.log_prob(actions)
    old_params = dist.params
    dist.update(new.expand(n, m, k))
    dist.log_prob(actions)
    kl = dist.kl_divergence(old_params, dist.params).double()
    assert torch.all(kl >= 0)
    ref = _brute_kl(old, new, 2).item()
    stderr = kl.std().item() / math.sqrt(n)
    assert abs(kl.mean().item() - ref) < 5 * stderr, (kl.mean().item(), ref, stderr)
    assert stderr < 0.05 * ref


def test_log_prob_mode_params_require_log_prob_call() -> None:
    dist = MultiCategoricalDistribution(2, 4)
    dist.update(torch.zeros(3, 2, 4))
    with pytest.raises(RuntimeError, match="log_prob"):
        _ = dist.params
    dist.log_prob(dist.sample())
    assert dist.params[0].shape == (3,)


def test_masked_stages_never_change_the_action_and_contribute_nothing() -> None:
    m, k, m_act = 6, 20, 3
    logits = _logits(500, m, k, seed=10)
    other = logits.clone()
    other[:, m_act:] = _logits(500, m - m_act, k, seed=11, scale=10.0)  # only masked stages differ
    dist = MultiCategoricalDistribution(m, k, active_depth=m_act, stored_params="logits_fp32")

    torch.manual_seed(123)
    dist.update(logits)
    a = dist.sample()
    lp, h, p = dist.log_prob(a), dist.entropy, dist.params
    torch.manual_seed(123)
    dist.update(other)
    b = dist.sample()
    assert torch.equal(a, b)
    assert torch.all(a[:, m_act:] == MASKED_INDEX)
    assert torch.equal(dist.deterministic_output(other)[:, m_act:], torch.full((500, m - m_act), -1.0))
    torch.testing.assert_close(dist.log_prob(b), lp)
    torch.testing.assert_close(dist.entropy, h)
    assert torch.all(dist.kl_divergence(p, dist.params).abs() < 1e-6)

    # garbage in the masked columns of the actions is ignored
    garbage = a.clone()
    garbage[:, m_act:] = 7.0
    torch.testing.assert_close(dist.log_prob(garbage), lp)

    # no gradient reaches the masked logits
    leaf = other.clone().requires_grad_(True)
    dist.update(leaf)
    (dist.log_prob(a).sum() + dist.entropy.sum()).backward()
    assert torch.all(leaf.grad[:, m_act:] == 0)
    assert torch.any(leaf.grad[:, :m_act] != 0)


def test_active_depth_is_validated_and_settable() -> None:
    with pytest.raises(ValueError, match="active_depth"):
        MultiCategoricalDistribution(8, 16, active_depth=0)
    with pytest.raises(ValueError, match="active_depth"):
        MultiCategoricalDistribution(8, 16, active_depth=9)
    dist = MultiCategoricalDistribution(8, 16)
    assert dist.active_depth == 8 and dist.input_dim == [8, 16]
    dist.active_depth = 2
    dist.update(torch.zeros(1, 8, 16))
    assert torch.equal(dist.sample()[0, 2:], torch.full((6,), -1.0))
    with pytest.raises(ValueError, match=r"\(\.\.\., 8, 16\)"):
        dist.update(torch.zeros(1, 8, 15))
    with pytest.raises(ValueError, match="stored_params"):
        MultiCategoricalDistribution(8, 16, stored_params="bf16")  # type: ignore[arg-type]


def test_deterministic_output_is_argmax_and_exports() -> None:
    m, k, m_act = 4, 9, 3
    logits = _logits(50, m, k, seed=12)
    dist = MultiCategoricalDistribution(m, k, active_depth=m_act)
    expected = logits.argmax(dim=-1).float()
    expected[:, m_act:] = MASKED_INDEX
    out = dist.deterministic_output(logits)
    assert out.dtype == torch.float32
    assert torch.equal(out, expected)
    dist.update(logits)
    assert torch.equal(dist.mean, expected)

    module = dist.as_deterministic_output_module()
    assert torch.equal(module(logits), expected)
    scripted = torch.jit.script(module)
    assert torch.equal(scripted(logits), expected)


def test_onnx_export_of_the_argmax_matches(tmp_path) -> None:
    onnx = pytest.importorskip("onnx")
    from onnx.reference import ReferenceEvaluator

    logits = _logits(7, 4, 9, seed=13)
    module = MultiCategoricalDistribution(4, 9, active_depth=2).as_deterministic_output_module().eval()
    path = tmp_path / "argmax.onnx"
    torch.onnx.export(module, (logits,), str(path), opset_version=18, input_names=["x"], output_names=["y"])
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    (got,) = ReferenceEvaluator(model).run(None, {"x": logits.numpy()})
    assert torch.equal(torch.from_numpy(got), module(logits))


def test_init_mlp_weights_gives_near_uniform_policy() -> None:
    from rsl_rl.models import MLPModel

    obs = TensorDict({"policy": torch.randn(32, 10)}, batch_size=[32])
    actor = MLPModel(
        obs,
        {"actor": ["policy"]},
        "actor",
        8,
        hidden_dims=[64],
        distribution_cfg={
            "class_name": "hmpzoo.models.distributions:MultiCategoricalDistribution",
            "num_codes": 1024,
            "active_depth": 5,
        },
    )
    actions = actor(obs, stochastic_output=True)
    assert actions.shape == (32, 8)
    entropy = actor.output_entropy
    assert torch.all(entropy > 0.999 * 5 * math.log(1024)), entropy.min()


def _storage(num_envs: int, steps: int, num_actions: int) -> RolloutStorage:
    obs = TensorDict({"policy": torch.zeros(num_envs, 1)}, batch_size=[num_envs])
    return RolloutStorage("rl", num_envs, steps, obs, [num_actions], "cpu")


def _transition(step: int, actions: torch.Tensor, params: tuple[torch.Tensor, ...]) -> RolloutStorage.Transition:
    """A transition whose observation is its row in the flattened (step, env) storage."""
    num_envs = actions.shape[0]
    t = RolloutStorage.Transition()
    row = step * num_envs + torch.arange(num_envs, dtype=torch.float32).unsqueeze(1)
    t.observations = TensorDict({"policy": row}, batch_size=[num_envs])
    t.actions, t.distribution_params = actions, params
    t.rewards, t.dones = torch.zeros(num_envs), torch.zeros(num_envs)
    t.values, t.actions_log_prob = torch.zeros(num_envs, 1), torch.zeros(num_envs)
    return t


@pytest.mark.parametrize("mode", MODES)
def test_actions_and_params_round_trip_through_rsl_rl_storage(mode: str) -> None:
    n, steps, m, k = 16, 3, 8, 1024
    dist = MultiCategoricalDistribution(m, k, active_depth=6, stored_params=mode)
    storage = _storage(n, steps, m)
    sent_actions, sent_params = [], []
    for step in range(steps):
        logits = _logits(n, m, k, seed=20 + step, scale=30.0)  # large logits: log-probs near 0 and near -1e4
        logits[0, 0, 0] = 1e6  # p ~ 1: log-prob ~ -0 (fp16 denormal / negative zero in the packed bits)
        dist.update(logits)
        actions = dist.sample()
        actions[1, :6] = float(k - 1)  # largest index
        dist.log_prob(actions)
        sent_actions.append(actions)
        sent_params.append(dist.params)
        storage.add_transition(_transition(step, actions, dist.params))
    assert storage.actions.dtype == torch.float32
    assert torch.equal(storage.actions, torch.stack(sent_actions))
    for i, p in enumerate(storage.distribution_params):
        assert torch.equal(p.view(torch.int32), torch.stack([sp[i] for sp in sent_params]).view(torch.int32))
    assert storage.distribution_params[0][0].numel() * 4 == dist.stored_bytes_per_step(n)

    # mini-batch gathers keep the bits too; the KL of a batch against its own stored params is 0
    flat_actions = torch.cat(sent_actions)
    flat_params = tuple(torch.cat([sp[i] for sp in sent_params]) for i in range(len(sent_params[0])))
    for batch in storage.mini_batch_generator(num_mini_batches=2, num_epochs=1):
        rows = batch.observations["policy"][:, 0].long()
        assert torch.equal(batch.actions, flat_actions[rows])
        for old, ref in zip(batch.old_distribution_params, flat_params, strict=True):
            assert torch.equal(old.view(torch.int32), ref[rows].view(torch.int32))
        kl = dist.kl_divergence(batch.old_distribution_params, tuple(p[rows] for p in flat_params))
        assert torch.all(kl.abs() < 1e-6)


def test_fp16_packing_round_trips_and_is_never_nan() -> None:
    logp = torch.log_softmax(_logits(10, 3, 7, seed=30, scale=50.0), dim=-1)  # odd M*K = 21: padded
    logp[0, 0, 0] = -float("inf")
    logp[0, 0, 1] = -0.0
    logp[0, 0, 2] = -1e-7
    packed = _pack_fp16(logp)
    assert packed.dtype == torch.float32 and packed.shape == (10, 11)
    assert not torch.isnan(packed).any()
    expected = logp.clamp(-1e4, 0).half().float()
    assert torch.equal(_unpack_fp16(packed, 3, 7), expected)


def test_custom_gradients_match_autograd_reference() -> None:
    """The hand-written backward of log-prob and entropy equals autograd through log_softmax."""
    m, k, m_act = 4, 33, 3
    torch.manual_seed(0)
    base = _logits(64, m, k, seed=40, scale=3.0)
    dist = MultiCategoricalDistribution(m, k, active_depth=m_act)
    dist.update(base)
    actions = dist.sample()
    w_lp, w_h = torch.randn(64), torch.randn(64)

    ours = base.clone().requires_grad_(True)
    dist.update(ours)
    ((w_lp * dist.log_prob(actions)).sum() + (w_h * dist.entropy).sum()).backward()

    ref = base.clone().requires_grad_(True)
    logp = torch.log_softmax(ref[:, :m_act], dim=-1)
    lp = logp.gather(-1, actions[:, :m_act].long().unsqueeze(-1)).squeeze(-1).sum(-1)
    h = -(logp.exp() * logp).sum(-1).sum(-1)
    ((w_lp * lp).sum() + (w_h * h).sum()).backward()

    torch.testing.assert_close(ours.grad, ref.grad, atol=1e-5, rtol=1e-4)
    assert torch.all(ours.grad[:, m_act:] == 0)
