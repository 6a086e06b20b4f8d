"""The HMP student: data flow and stop-gradients, deployment paths, ablations, checkpoints, loss."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save as st_save

from hmpzoo.models.config import HistoryEncoderSpec, HMPSpec, RVQSpec
from hmpzoo.models.hmp import HMP, STATE_KEY_PREFIXES
from hmpzoo.models.normalizer import RunningNorm
from hmpzoo.train.distill_config import DistillLossSpec
from hmpzoo.train.distill_loss import distill_loss, distill_loss_from_output, magnitude_weight, temporal_loss
from hmpzoo.zoo.checkpoint import CONFIG_NAME, WEIGHTS_NAME, CheckpointError

N = 24


def _spec(**kw) -> HMPSpec:
    base = {
        "latent_dim": 16,
        "history": HistoryEncoderSpec(channels=(8,), out_dim=12),
        "ref_hidden": (32,),
        "prop_hidden": (32,),
        "decoder_hidden": (32, 24),
        "rvq": RVQSpec(stages=4, codes=16, dim=16),
    }
    return HMPSpec(**{**base, **kw})


def _batch(n: int = N, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 93, generator=g), torch.randn(n, 10, 93, generator=g), torch.randn(n, 64, generator=g)


def _trained(seed: int = 0) -> HMP:
    torch.manual_seed(seed)
    hmp = HMP(_spec()).train()
    for i in range(3):
        hmp.forward_train(*_batch(seed=i))
    return hmp.eval()


def _grads(module: torch.nn.Module) -> float:
    return sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)


def test_default_spec_matches_the_paper() -> None:
    s = HMPSpec()
    assert (s.obs_dim, s.motion_dim, s.action_dim, s.latent_dim) == (93, 64, 29, 128)
    assert (s.rvq.stages, s.rvq.codes, s.rvq.dim, s.rvq.decay, s.rvq.beta) == (8, 1024, 128, 0.99, 1.0)
    assert s.rvq.estimator == "rotation" and s.rvq.dropout and s.history.out_dim == 128


def test_forward_train_shapes_and_relations() -> None:
    hmp = _trained()
    p, hist, m = _batch()
    out = hmp.forward_train(p, hist, m)
    assert out.action.shape == (N, 29) and out.eta.shape == (N, 12)
    for t in (out.z_ref, out.z_prop, out.y, out.yhat, out.zhat):
        assert t.shape == (N, 16)
    torch.testing.assert_close(out.y, out.z_ref - out.z_prop)
    torch.testing.assert_close(out.zhat, out.z_prop + out.yhat)
    assert out.rvq.depth == 4 and (out.rvq.indices >= 0).all()  # eval: full depth


def test_decoder_is_observation_injected() -> None:
    hmp = HMP(_spec())
    cond = 93 + 12
    ins = [layer.in_features for layer in hmp.decoder.hidden]
    assert ins == [16 + cond, 32 + cond]
    assert hmp.decoder.out.in_features == 24
    # The last hidden layer reads p directly: its input changes with p at a fixed previous layer.
    p, hist, _ = _batch()
    z = torch.zeros(N, 16)
    a0 = hmp.decode(p, hist, z, ablation="no_prop")
    seen = []
    hook = hmp.decoder.hidden[1].register_forward_hook(lambda mod, inp, out: seen.append(inp[0][:, 32:]))
    hmp.decode(p, hist, z, ablation="no_prop")
    hook.remove()
    assert torch.equal(seen[0][:, :93], hmp.obs_norm(p))
    assert a0.shape == (N, 29)


def test_action_loss_gives_no_gradient_to_P_and_none_to_the_codebook() -> None:
    hmp = HMP(_spec()).train()
    p, hist, m = _batch()
    out = hmp.forward_train(p, hist, m)
    out.action.pow(2).mean().backward()
    assert _grads(hmp.prop_encoder) == 0.0
    assert _grads(hmp.decoder) > 0 and _grads(hmp.ref_encoder) > 0 and _grads(hmp.history) > 0
    assert list(hmp.rvq.parameters()) == [] and hmp.rvq.embed.grad is None
    # The magnitude term does reach P: the test can see a gradient when there is one.
    hmp.zero_grad()
    out = hmp.forward_train(p, hist, m)
    (out.zhat - out.z_prop).pow(2).mean().backward()
    assert _grads(hmp.prop_encoder) > 0


def test_commitment_loss_trains_E_not_P() -> None:
    hmp = HMP(_spec()).train()
    out = hmp.forward_train(*_batch())
    out.rvq.commit_loss.backward()
    assert _grads(hmp.ref_encoder) > 0 and _grads(hmp.prop_encoder) == 0.0 and _grads(hmp.decoder) == 0.0


def test_act_reproduces_forward_train_bit_for_bit() -> None:
    hmp = _trained()
    p, hist, m = _batch(seed=5)
    with torch.no_grad():
        out = hmp.forward_train(p, hist, m)
        for depth in (None, 2):
            o = hmp.forward_train(p, hist, m, depth=depth) if depth else out
            a = hmp.act(p, hist, o.rvq.indices, depth)
            assert torch.equal(a, o.action)
        eta = hmp.encode_history(hist)
        assert torch.equal(hmp.act(p, None, out.rvq.indices, eta=eta), out.action)
        assert torch.equal(hmp.decode(p, hist, out.yhat), out.action)


def test_ablations() -> None:
    hmp = _trained()
    p, hist, m = _batch(seed=6)
    with torch.no_grad():
        idx = hmp.forward_train(p, hist, m).rvq.indices
        other = torch.randint(0, 16, idx.shape)
        # y_hat = 0: the codes do not matter
        a = hmp.act(p, hist, idx, ablation="no_residual")
        assert torch.equal(a, hmp.act(p, hist, other, ablation="no_residual"))
        assert torch.equal(a, hmp.decode(p, hist, torch.zeros(N, 16)))
        assert not torch.equal(a, hmp.act(p, hist, idx))
        # z_prop = 0: P does not matter
        b = hmp.act(p, hist, idx, ablation="no_prop")
        assert torch.equal(b, hmp.forward_train(p, hist, m, ablation="no_prop").action)
        hmp.prop_encoder[-1].bias.add_(1.0)
        assert torch.equal(b, hmp.act(p, hist, idx, ablation="no_prop"))
        assert not torch.equal(a, hmp.act(p, hist, idx, ablation="no_residual"))
    with pytest.raises(ValueError, match="unknown ablation"):
        hmp.act(p, hist, idx, ablation="nope")  # type: ignore[arg-type]


def test_freeze() -> None:
    hmp = _trained().train().freeze()
    assert not any(p.requires_grad for p in hmp.parameters())
    hmp.train()
    assert not hmp.training and not hmp.rvq.training
    before = {k: v.clone() for k, v in hmp.state_dict().items()}
    hmp.forward_train(*_batch(seed=9))
    for k, v in hmp.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_training_forward_updates_normalisers_and_codebooks() -> None:
    hmp = HMP(_spec()).train()
    p, hist, m = _batch()
    hmp.forward_train(p, hist, m, depth=4)
    assert hmp.obs_norm.count.item() == N and hmp.motion_norm.count.item() == N
    torch.testing.assert_close(hmp.obs_norm.mean, p.mean(0))
    assert hmp.rvq.initialised.all()


def test_running_norm_matches_full_batch_moments() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(300, 5, generator=g) * torch.tensor([1.0, 2.0, 3.0, 0.1, 10.0]) + 4.0
    norm = RunningNorm(5)
    for chunk in (x[:7], x[7:100], x[100:]):
        norm.update(chunk)
    torch.testing.assert_close(norm.mean, x.mean(0))
    torch.testing.assert_close(norm.var, x.var(0, unbiased=False), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(
        norm(x), (x - x.mean(0)) / torch.sqrt(x.var(0, unbiased=False) + 1e-2), rtol=1e-4, atol=1e-4
    )


def test_input_shapes_are_checked() -> None:
    hmp = HMP(_spec())
    p, hist, m = _batch()
    with pytest.raises(ValueError, match=r"hist must be \(N, 10, 93\)"):
        hmp.forward_train(p, hist[:, :5], m)
    with pytest.raises(ValueError, match=r"m must be \(N, 64\)"):
        hmp.forward_train(p, hist, m[:, :10])
    with pytest.raises(ValueError, match="give hist"):
        hmp.act(p, None, torch.zeros(N, 4, dtype=torch.long))


def test_spec_dims_must_agree() -> None:
    with pytest.raises(ValueError, match=r"rvq.dim \(16\) must equal latent_dim \(128\)"):
        HMPSpec(rvq=RVQSpec(dim=16))


# ----------------------------------------------------------------------------- checkpoints


def test_save_load_round_trip_is_bit_exact(tmp_path: Path) -> None:
    hmp = _trained()
    hashes = hmp.save_pretrained(tmp_path)
    assert set(hashes) == {CONFIG_NAME, WEIGHTS_NAME}
    again = HMP.from_pretrained(tmp_path)
    assert again.spec == hmp.spec
    sd, sd2 = hmp.state_dict(), again.state_dict()
    assert list(sd) == list(sd2)
    for k in sd:
        assert sd[k].dtype == sd2[k].dtype and torch.equal(sd[k], sd2[k]), k
    p, hist, m = _batch(seed=3)
    with torch.no_grad():
        idx = hmp.forward_train(p, hist, m).rvq.indices
        assert torch.equal(hmp.act(p, hist, idx), again.eval().act(p, hist, idx))
    config = json.loads((tmp_path / CONFIG_NAME).read_text())
    assert config["model_type"] == "hmp" and config["format_version"] == 1
    assert config["spec"]["rvq"]["estimator"] == "rotation"


def test_checkpoint_key_schema_is_stable() -> None:
    keys = list(HMP(HMPSpec()).state_dict())
    assert all(k.startswith(STATE_KEY_PREFIXES) for k in keys)
    assert keys == [
        "history.conv.0.weight",
        "history.conv.0.bias",
        "history.conv.2.weight",
        "history.conv.2.bias",
        "history.head.1.weight",
        "history.head.1.bias",
        "ref_encoder.0.weight",
        "ref_encoder.0.bias",
        "ref_encoder.2.weight",
        "ref_encoder.2.bias",
        "ref_encoder.4.weight",
        "ref_encoder.4.bias",
        "prop_encoder.0.weight",
        "prop_encoder.0.bias",
        "prop_encoder.2.weight",
        "prop_encoder.2.bias",
        "prop_encoder.4.weight",
        "prop_encoder.4.bias",
        "decoder.hidden.0.weight",
        "decoder.hidden.0.bias",
        "decoder.hidden.1.weight",
        "decoder.hidden.1.bias",
        "decoder.hidden.2.weight",
        "decoder.hidden.2.bias",
        "decoder.out.weight",
        "decoder.out.bias",
        "rvq.embed",
        "rvq.embed_sum",
        "rvq.cluster_size",
        "rvq.initialised",
        "obs_norm.mean",
        "obs_norm.var",
        "obs_norm.count",
        "motion_norm.mean",
        "motion_norm.var",
        "motion_norm.count",
    ]


def test_wrong_shape_is_refused(tmp_path: Path) -> None:
    HMP(_spec(prop_hidden=(40,))).save_pretrained(tmp_path)
    config = json.loads((tmp_path / CONFIG_NAME).read_text())
    config["spec"]["prop_hidden"] = [32]
    (tmp_path / CONFIG_NAME).write_text(json.dumps(config))
    with pytest.raises(
        CheckpointError, match=r"'prop_encoder.0.weight' has shape \(40, 105\), the model expects \(32, 105\)"
    ):
        HMP.from_pretrained(tmp_path)


def test_wrong_dtype_and_missing_key_are_refused(tmp_path: Path) -> None:
    hmp = HMP(_spec())
    sd = hmp.state_dict()
    hmp.save_pretrained(tmp_path)
    cfg = (tmp_path / CONFIG_NAME).read_text()
    bad = {**sd, "rvq.embed": sd["rvq.embed"].double()}
    (tmp_path / WEIGHTS_NAME).write_bytes(st_save({k: v.contiguous() for k, v in bad.items()}))
    with pytest.raises(CheckpointError, match="'rvq.embed' has dtype torch.float64, the model expects torch.float32"):
        HMP.from_pretrained(tmp_path)
    missing = {k: v.contiguous() for k, v in sd.items() if not k.startswith("ref_encoder.")}
    (tmp_path / WEIGHTS_NAME).write_bytes(st_save(missing))
    with pytest.raises(CheckpointError, match="missing ref_encoder.0.bias"):
        HMP.from_pretrained(tmp_path)
    assert (tmp_path / CONFIG_NAME).read_text() == cfg


def test_nan_weights_are_refused(tmp_path: Path) -> None:
    hmp = HMP(_spec())
    with torch.no_grad():
        hmp.decoder.out.weight[0, 0] = float("nan")
    with pytest.raises(CheckpointError, match="'decoder.out.weight' holds 1 NaN or Inf"):
        hmp.save_pretrained(tmp_path / "a")
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())
    HMP(_spec()).save_pretrained(tmp_path / "b")
    sd = {k: v.contiguous() for k, v in hmp.state_dict().items()}
    (tmp_path / "b" / WEIGHTS_NAME).write_bytes(st_save(sd))
    with pytest.raises(CheckpointError, match="NaN or Inf"):
        HMP.from_pretrained(tmp_path / "b")


def test_pickle_payload_is_refused(tmp_path: Path) -> None:
    hmp = HMP(_spec())
    hmp.save_pretrained(tmp_path)
    torch.save(hmp.state_dict(), tmp_path / WEIGHTS_NAME)
    with pytest.raises(CheckpointError, match="zip archive .* pickle-based weights are refused"):
        HMP.from_pretrained(tmp_path)


def test_bad_config_is_refused(tmp_path: Path) -> None:
    HMP(_spec()).save_pretrained(tmp_path)
    config = json.loads((tmp_path / CONFIG_NAME).read_text())
    for change, message in (
        ({"model_type": "expert"}, "model_type is 'expert', expected 'hmp'"),
        ({"format_version": 2}, "format_version 2 is not supported"),
        ({"spec": {**config["spec"], "rvq": {**config["spec"]["rvq"], "estimator": "x"}}}, "spec.rvq.estimator"),
        ({"spec": {**config["spec"], "extra": 1}}, "spec.extra: Extra inputs are not permitted"),
    ):
        (tmp_path / CONFIG_NAME).write_text(json.dumps({**config, **change}))
        with pytest.raises(CheckpointError, match=message):
            HMP.from_pretrained(tmp_path)


# ----------------------------------------------------------------------------- distillation loss


def test_magnitude_schedule() -> None:
    spec = DistillLossSpec(magnitude_anneal_iterations=100, magnitude_start=0.0, magnitude=1.0)
    assert [magnitude_weight(i, spec) for i in (0, 25, 50, 100, 1000)] == [0.0, 0.25, 0.5, 1.0, 1.0]
    assert magnitude_weight(-5, spec) == 0.0
    assert magnitude_weight(3, DistillLossSpec(magnitude_anneal_iterations=0)) == 1.0
    d = DistillLossSpec()
    assert (d.action, d.magnitude, d.temporal, d.commit) == (10.0, 1.0, 0.05, 1.0)


def test_distill_loss_on_hand_made_sequences() -> None:
    T, n = 3, 2
    a = torch.zeros(T, n, 2)
    a_exp = torch.ones(T, n, 2)  # L_a = 1
    zp = torch.zeros(T, n, 2)
    zp[1, 0] = torch.tensor([2.0, 0.0])  # jump into t=1 for env 0
    yh = torch.zeros(T, n, 2)
    yh[2, 1] = torch.tensor([0.0, 4.0])  # jump into t=2 for env 1, masked: env 1 done at t=1
    zhat = zp + yh
    done = torch.tensor([[False, False], [False, True], [False, False]])
    commit = torch.tensor(0.5)
    spec = DistillLossSpec(magnitude_anneal_iterations=10)
    out = distill_loss(a, a_exp, zhat, zp, yh, commit, done, iteration=5, spec=spec)
    assert out.action.item() == pytest.approx(1.0)
    assert out.magnitude.item() == pytest.approx(16 / 2 / 6)  # y_hat^2 averaged over (T, N, d)
    # pairs (0->1, 1->2) x 2 envs; the pair crossing env 1's termination is masked: 3 pairs.
    # env 0: 0->1: mean([4, 0]) = 2; 1->2: 2; env 1: 0->1: 0.
    assert out.temporal.item() == pytest.approx(4 / 3)
    assert out.lambda_m == 0.5
    assert out.total.item() == pytest.approx(10 * 1 + 0.5 * 16 / 12 + 0.05 * 4 / 3 + 1 * 0.5)
    assert set(out.as_floats()) == {
        "loss/total",
        "loss/action",
        "loss/magnitude",
        "loss/temporal",
        "loss/commit",
        "lambda_m",
    }
    # Unmasked, the jump at env 1 would count.
    unmasked = temporal_loss(zp, yh, torch.zeros(T, n, dtype=torch.bool))
    assert unmasked.item() == pytest.approx((2 + 2 + 0 + 8) / 4)
    assert temporal_loss(zp[:1], yh[:1], done[:1]).item() == 0.0


def test_distill_loss_from_an_hmp_forward_trains() -> None:
    torch.manual_seed(0)
    hmp = HMP(_spec()).train()
    T, n = 4, 16
    p, hist, m = _batch(T * n)
    a_exp = torch.tanh(p[:, :29]).reshape(T, n, 29)
    done = torch.zeros(T, n, dtype=torch.bool)
    opt = torch.optim.Adam(hmp.parameters(), lr=3e-3)
    spec = DistillLossSpec(magnitude_anneal_iterations=0)
    first = None
    for it in range(60):
        out = hmp.forward_train(p, hist, m)
        loss = distill_loss_from_output(out, a_exp, done, iteration=it, spec=spec)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
        first = first if first is not None else loss.action.item()
    assert loss.action.item() < 0.5 * first
    with pytest.raises(ValueError, match=r"done must be \(T, N\)"):
        distill_loss_from_output(out, a_exp, done[:, :3], iteration=0, spec=spec)
