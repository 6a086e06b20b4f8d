"""Residual VQ: estimators (rotation trick, STE), EMA codebooks, dead codes, dropout, lookup."""

from __future__ import annotations

import math

import pytest
import torch

from hmpzoo.models.config import RVQSpec
from hmpzoo.models.rvq import ResidualVQ, quantize_estimate, rotation_trick


def _pairs(d: int = 16, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows of (u, e): generic, near-parallel, near-opposite, exactly opposite, different scales."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(12, d, generator=g, dtype=torch.float64)
    e = torch.randn(12, d, generator=g, dtype=torch.float64)
    e[4] = 0.5 * u[4] + 1e-3 * torch.randn(d, generator=g, dtype=torch.float64)  # near-parallel
    e[5] = -2.0 * u[5] + 1e-3 * torch.randn(d, generator=g, dtype=torch.float64)  # near-opposite
    e[6] = -0.3 * u[6] + 1e-5 * torch.randn(d, generator=g, dtype=torch.float64)  # nearer still
    e[7] = -1.0 * u[7]  # exactly opposite
    e[8] = 1e-3 * e[8]
    u[9] = 1e3 * u[9]
    return u, e


def _rotation_matrix(u: torch.Tensor, e: torch.Tensor, eps: float = 1e-6) -> tuple[float, torch.Tensor]:
    """lambda and R = I - 2 r r^T + 2 e_hat u_hat^T for one pair, built explicitly in float64."""
    u, e = u.double(), e.double()
    u_hat, e_hat = u / u.norm(), e / e.norm()
    s = u_hat + e_hat
    r = torch.zeros_like(s) if s.norm() < eps else s / s.norm()
    eye = torch.eye(u.numel(), dtype=torch.float64)
    return float(e.norm() / u.norm()), eye - 2.0 * torch.outer(r, r) + 2.0 * torch.outer(e_hat, u_hat)


def test_rotation_matrix_of_the_test_maps_u_onto_e() -> None:
    u, e = _pairs()
    for i in range(u.shape[0]):
        lam, R = _rotation_matrix(u[i], e[i])
        torch.testing.assert_close(lam * R @ u[i], e[i], rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(R.T @ R, torch.eye(u.shape[1], dtype=torch.float64), rtol=0, atol=1e-9)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotation_trick_forward_value_is_the_code(dtype: torch.dtype) -> None:
    u, e = (x.to(dtype) for x in _pairs())
    out = rotation_trick(u, e)
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(out, e, rtol=tol, atol=tol * e.abs().max().item())
    for est in ("rotation", "ste"):
        assert torch.equal(quantize_estimate(u.requires_grad_(), e, est), e)  # bit for bit


def test_rotation_trick_gradient_is_lambda_R_transpose_g() -> None:
    u, e = _pairs(seed=1)
    u.requires_grad_(True)
    g = torch.randn(u.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    (quantize_estimate(u, e, "rotation") * g).sum().backward()
    for i in range(u.shape[0]):
        lam, R = _rotation_matrix(u[i].detach(), e[i])
        torch.testing.assert_close(u.grad[i], lam * R.T @ g[i], rtol=1e-8, atol=1e-8)
    # Not the STE's gradient (the test can tell them apart).
    assert not torch.allclose(u.grad, g)


def test_rotation_trick_gradient_in_float32_matches_float64_reference() -> None:
    u64, e64 = (x.float().double() for x in _pairs(seed=3))  # the reference sees the same inputs
    u = u64.float().requires_grad_(True)
    g = torch.randn(u.shape, generator=torch.Generator().manual_seed(4))
    (quantize_estimate(u, e64.float(), "rotation") * g).sum().backward()
    assert u.grad.dtype == torch.float32
    for i in range(u.shape[0]):
        lam, R = _rotation_matrix(u64[i], e64[i])
        torch.testing.assert_close(u.grad[i].double(), lam * R.T @ g[i].double(), rtol=1e-4, atol=1e-4)


def test_rotation_trick_computes_in_float32_for_half_inputs() -> None:
    u = torch.randn(5, 8).to(torch.bfloat16).requires_grad_(True)
    e = torch.randn(5, 8).to(torch.bfloat16)
    out = quantize_estimate(u, e, "rotation")
    assert out.dtype == torch.bfloat16 and torch.equal(out, e)
    out.float().sum().backward()
    assert u.grad is not None and torch.isfinite(u.grad.float()).all()


def test_ste_passes_the_gradient_unchanged_and_degenerate_rows_fall_back_to_it() -> None:
    u, e = _pairs()
    g = torch.randn(u.shape, dtype=torch.float64)
    x = u.clone().requires_grad_(True)
    (quantize_estimate(x, e, "ste") * g).sum().backward()
    assert torch.equal(x.grad, g)
    z = torch.zeros(2, 16, dtype=torch.float64, requires_grad=True)  # |u| = 0: rotation undefined
    out = quantize_estimate(z, e[:2], "rotation")
    (out * g[:2]).sum().backward()
    assert torch.equal(out, e[:2]) and torch.equal(z.grad, g[:2])


def _dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact pairwise distances (torch.cdist's matmul form loses digits): (A, d), (B, d) -> (A, B)."""
    return (a[:, None] - b[None]).norm(dim=-1)


def _small_rvq(**kw) -> ResidualVQ:
    spec = RVQSpec(**{"stages": 1, "codes": 3, "dim": 2, "dead_code_threshold": 0.0, "dropout": False, **kw})
    q = ResidualVQ(spec)
    q.embed[0] = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    q.cluster_size[0] = torch.tensor([1.0, 2.0, 3.0])
    q.embed_sum[0] = q.embed[0] * q.cluster_size[0, :, None]
    q.initialised[:] = True
    return q


def test_ema_update_on_a_hand_computed_batch() -> None:
    q = _small_rvq(decay=0.9, laplace_eps=1e-5).train()
    y = torch.tensor([[1.0, 1.0], [9.0, 1.0], [11.0, -1.0], [-1.0, 0.0]])
    out = q(y)
    assert out.indices[:, 0].tolist() == [0, 1, 1, 0]
    # commitment: mean of (y - e)^2 over 4 x 2 entries: (2 + 2 + 2 + 1) / 8
    assert out.commit_loss.item() == pytest.approx(7 / 8)
    # c = 0.9 [1, 2, 3] + 0.1 [2, 2, 0];  s = 0.9 c_old e_old + 0.1 sum of assigned rows
    c = [1.1, 2.0, 2.7]
    s = [[0.0, 0.1], [20.0, 0.0], [0.0, 27.0]]
    n, eps = sum(c), 1e-5
    smooth = [(ck + eps) / (n + 3 * eps) * n for ck in c]
    expected = torch.tensor([[sk / smooth[k] for sk in s[k]] for k in range(3)])
    torch.testing.assert_close(q.cluster_size[0], torch.tensor(c))
    torch.testing.assert_close(q.embed_sum[0], torch.tensor(s))
    torch.testing.assert_close(q.embed[0], expected)
    # ... which is close to the plain means: [0, 0.1/1.1], [10, 0], [0, 10]
    torch.testing.assert_close(
        q.embed[0], torch.tensor([[0.0, 0.1 / 1.1], [10.0, 0.0], [0.0, 10.0]]), atol=1e-3, rtol=0
    )


def test_eval_mode_changes_nothing() -> None:
    q = _small_rvq().eval()
    before = {k: v.clone() for k, v in q.state_dict().items()}
    q(torch.randn(10, 2))
    for k, v in q.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_first_training_forward_initialises_codes_from_the_batch() -> None:
    torch.manual_seed(0)
    # decay ~ 1: the EMA step after the initialisation leaves the codes where they started
    q = ResidualVQ(RVQSpec(stages=2, codes=8, dim=4, dropout=False, decay=1 - 1e-7)).train()
    y = torch.randn(32, 4)
    assert not q.initialised.any()
    out = q(y)
    assert q.initialised.all()
    dist = _dist(q.embed[0], y).min(dim=1).values
    assert dist.max() < 1e-4  # every stage-1 code is one of the batch's rows
    assert len({tuple(r.tolist()) for r in q.embed[0]}) == 8  # drawn without replacement
    r2 = y - q.embed[0][out.indices[:, 0]]
    assert _dist(q.embed[1], r2).min(dim=1).values.max() < 1e-4  # stage 2: its own residuals


def test_dead_codes_are_reinitialised_from_current_residuals() -> None:
    torch.manual_seed(0)
    q = _small_rvq(decay=0.9, dead_code_threshold=0.5).train()
    q.cluster_size[0, 2] = 0.5  # code 2 unused this batch: 0.9 * 0.5 = 0.45 < 0.5 -> dead
    y = torch.tensor([[1.0, 1.0], [9.0, 1.0], [11.0, -1.0], [-1.0, 0.0]])
    out = q(y)
    assert out.revived.tolist() == [1]
    assert any(torch.equal(q.embed[0, 2], row) for row in y)
    assert q.cluster_size[0, 2].item() == 1.0 and torch.equal(q.embed_sum[0, 2], q.embed[0, 2])
    assert q.cluster_size[0, 0].item() == pytest.approx(1.1)  # live codes untouched by the rule


def _rvq8(**kw) -> ResidualVQ:
    torch.manual_seed(0)
    q = ResidualVQ(RVQSpec(stages=8, codes=16, dim=8, **kw))
    q.embed.copy_(torch.randn(8, 16, 8) * torch.logspace(0, -2, 8)[:, None, None])
    q.initialised[:] = True
    return q


def test_dropout_only_first_stages_contribute() -> None:
    q = _rvq8(dead_code_threshold=0.0).eval()
    y = torch.randn(64, 8)
    out = q(y, depth=3)
    assert out.depth == 3
    assert (out.indices[:, 3:] == -1).all() and (out.indices[:, :3] >= 0).all()
    assert torch.equal(out.yhat, q.lookup(out.indices, 3))
    assert len(out.codes) == 3 and torch.isnan(out.perplexity[3:]).all()
    assert torch.equal(out.yhat, out.codes[0] + out.codes[1] + out.codes[2])
    # The commitment loss by hand over the 3 active stages.
    r, total = y.clone(), 0.0
    for m in range(3):
        e = q.embed[m][_dist(r, q.embed[m]).argmin(1)]
        total += (r - e).pow(2).mean().item()
        r = r - e
    assert out.commit_loss.item() == pytest.approx(total / 3, rel=1e-5)
    assert out.residual_norms[3].item() == pytest.approx(r.norm(dim=1).mean().item(), rel=1e-5)
    # Changing the codebooks of inactive stages changes neither y_hat nor the loss.
    q.embed[3:] = torch.randn(5, 16, 8)
    again = q(y, depth=3)
    assert torch.equal(again.yhat, out.yhat) and torch.equal(again.commit_loss, out.commit_loss)
    # ... while stage 3's codebook does matter.
    q.embed[2] = torch.randn(16, 8)
    assert not torch.equal(q(y, depth=3).yhat, out.yhat)


def test_dropout_in_training_gives_no_gradient_and_no_update_to_inactive_stages() -> None:
    q = _rvq8(dead_code_threshold=0.0).train()
    y = torch.randn(64, 8, requires_grad=True)
    before = q.embed.clone()
    out = q(y, depth=2)
    assert torch.equal(q.embed[2:], before[2:]) and not torch.equal(q.embed[:2], before[:2])
    assert out.revived.tolist() == [0] * 8


def test_depth_sampling() -> None:
    q = _rvq8().train()
    torch.manual_seed(0)
    depths = {q.sample_depth() for _ in range(400)}
    assert depths == set(range(1, 9))
    assert q.eval().sample_depth() == 8
    assert ResidualVQ(RVQSpec(dropout=False)).train().sample_depth() == 8
    with pytest.raises(ValueError, match="depth must be in 1..8"):
        q(torch.randn(2, 8), depth=9)


def test_codebook_gets_no_gradient() -> None:
    q = _rvq8().train()
    assert list(q.parameters()) == []
    q.embed.requires_grad_(True)  # even if someone asks for it
    y = torch.randn(32, 8, requires_grad=True)
    out = q(y, depth=8)
    (out.yhat.pow(2).sum() + out.commit_loss).backward()
    assert q.embed.grad is None
    assert y.grad is not None and y.grad.abs().sum() > 0


def test_commitment_gradient_reaches_the_input() -> None:
    q = _rvq8().eval()
    y = torch.randn(32, 8, requires_grad=True)
    out = q(y, depth=1)
    out.commit_loss.backward()
    e = q.embed[0][out.indices[:, 0]]
    torch.testing.assert_close(y.grad, 2 * (y.detach() - e) / y.numel())


def test_lookup() -> None:
    q = _rvq8().eval()
    y = torch.randn(20, 8)
    out = q(y)
    assert torch.equal(q.lookup(out.indices), out.yhat)
    idx = out.indices.clone()
    idx[:, 5:] = -1
    assert torch.equal(q.lookup(idx, 5), q.lookup(out.indices, 5))
    manual = sum(q.embed[m][out.indices[:, m]] for m in range(5))
    torch.testing.assert_close(q.lookup(idx, 5), manual)
    assert (q.lookup(idx, 0) == 0).all()
    with pytest.raises(ValueError, match="must lie in 0..15"):
        q.lookup(idx, 6)
    with pytest.raises(ValueError, match=r"indices must be \(N, 8\)"):
        q.lookup(idx[:, :4], 2)


def test_perplexity_and_usage() -> None:
    q = ResidualVQ(RVQSpec(stages=1, codes=8, dim=2, dropout=False)).eval()
    q.embed[0] = torch.arange(16, dtype=torch.float32).reshape(8, 2) * 10
    y = q.embed[0][torch.tensor([0, 1, 2, 3] * 5)]
    out = q(y)
    assert out.perplexity[0].item() == pytest.approx(4.0)
    assert out.usage[0].item() == pytest.approx(0.5)
    y2 = q.embed[0][torch.tensor([0, 0, 0, 1])]
    p = torch.tensor([0.75, 0.25])
    assert q(y2).perplexity[0].item() == pytest.approx(math.exp(-(p * p.log()).sum().item()), rel=1e-6)


def test_training_reduces_quantisation_error() -> None:
    """EMA + dead codes on a mixture of 32 clusters: the residual after 2 stages shrinks."""
    torch.manual_seed(0)
    centres = torch.randn(32, 8) * 3
    q = ResidualVQ(RVQSpec(stages=2, codes=32, dim=8, dropout=False, decay=0.8)).train()
    errs = []
    for _ in range(60):
        y = centres[torch.randint(0, 32, (512,))] + 0.05 * torch.randn(512, 8)
        errs.append(q(y).residual_norms[2].item())
    assert errs[-1] < 0.25 * errs[0]
    assert errs[-1] < 0.3


def test_spec_validation() -> None:
    with pytest.raises(ValueError, match="estimator"):
        RVQSpec(estimator="gumbel")
    with pytest.raises(ValueError, match="decay"):
        RVQSpec(decay=1.0)
    with pytest.raises(ValueError, match=r"expects \(N, 128\)"):
        ResidualVQ(RVQSpec())(torch.randn(4, 64))


def test_loading_an_uninitialised_state_initialises_again() -> None:
    torch.manual_seed(0)
    q = ResidualVQ(RVQSpec(stages=2, codes=8, dim=4, dropout=False)).train()
    fresh = {k: v.clone() for k, v in q.state_dict().items()}
    q(torch.randn(32, 4))
    assert q.initialised.all()
    q.load_state_dict(fresh)
    y = torch.randn(32, 4) + 100.0  # far from any earlier code
    q(y)
    assert q.initialised.all() and (q.embed[0].mean() > 50).item()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fast_rotation_gradient_equals_autograd_of_the_literal_formula(dtype: torch.dtype) -> None:
    u, e = (x.to(dtype) for x in _pairs(seed=7))
    g = torch.randn(u.shape, generator=torch.Generator().manual_seed(8), dtype=dtype)
    a = u.clone().requires_grad_(True)
    (rotation_trick(a, e) * g).sum().backward()
    b = u.clone().requires_grad_(True)
    (quantize_estimate(b, e, "rotation") * g).sum().backward()
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(b.grad, a.grad, rtol=tol, atol=tol)


@pytest.mark.parametrize("estimator", ["rotation", "ste"])
def test_batched_and_stage_by_stage_estimates_agree(estimator: str) -> None:
    """The GPU path (one call over all stages) gives the CPU path's values and gradients."""
    from hmpzoo.models.rvq import estimates_batched, estimates_by_stage

    g = torch.Generator().manual_seed(0)
    U0, E = torch.randn(3, 64, 8, generator=g), torch.randn(3, 64, 8, generator=g)
    E[1, :4] = -U0[1, :4]  # exactly opposite rows: the reflection branch
    w = torch.randn(3, 64, 8, generator=g)
    grads, values = [], []
    for how in (estimates_by_stage, estimates_batched):
        U = U0.clone().requires_grad_(True)
        q, commit = how(U, E, estimator, 1e-6)
        ((torch.stack(q) * w).sum() + commit).backward()
        values.append((torch.stack(q), commit.detach()))
        grads.append(U.grad)
    assert torch.equal(values[0][0], E) and torch.equal(values[1][0], E)  # the value is the code, bit for bit
    torch.testing.assert_close(values[0][1], values[1][1])
    torch.testing.assert_close(grads[0], grads[1])
