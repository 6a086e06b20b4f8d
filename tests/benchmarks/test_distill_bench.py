"""One HMP distillation update of 8,192 samples (M = 8, K = 1024, d = 128) on CPU, and the quantizer's share.

Run: pytest tests/benchmarks/test_distill_bench.py --benchmark-enable
Target (issue 4): under 1 s on this 2-core CPU. With benchmarks disabled (the
default tier) each test runs its update once, as a smoke test of the full path.
"""

from __future__ import annotations

import statistics
import time

import pytest
import torch

from hmpzoo.models.hmp import HMP, HMPSpec
from hmpzoo.train.distill_loss import DistillLossSpec, distill_loss_from_output

T, ENVS = 8, 1024  # 8,192 samples: 8 consecutive steps of 1,024 envs
TARGET_S = 1.0


class _Setup:
    def __init__(self) -> None:
        torch.manual_seed(0)
        self.hmp = HMP(HMPSpec()).train()
        n = T * ENVS
        self.p = torch.randn(n, 93)
        self.hist = torch.randn(n, 10, 93)
        self.m = torch.randn(n, 64)
        self.a_exp = torch.randn(T, ENVS, 29)
        self.done = torch.rand(T, ENVS) < 0.02
        self.opt = torch.optim.Adam(self.hmp.parameters(), lr=1e-3)
        self.loss_spec = DistillLossSpec()
        self.y = torch.randn(n, 128) * 0.5
        self.update(8)  # initialises the codebooks and Adam's state

    def update(self, depth: int | None) -> float:
        out = self.hmp.forward_train(self.p, self.hist, self.m, depth=depth)
        loss = distill_loss_from_output(out, self.a_exp, self.done, iteration=100, spec=self.loss_spec)
        self.opt.zero_grad(set_to_none=True)
        loss.total.backward()
        self.opt.step()
        return float(loss.total.detach())

    def quantize(self) -> None:
        y = self.y.clone().requires_grad_(True)
        out = self.hmp.rvq(y, depth=8)
        (out.yhat.sum() + out.commit_loss).backward()


@pytest.fixture(scope="module")
def setup() -> _Setup:
    return _Setup()


def _interleaved_medians(a, b, n: int = 5) -> tuple[float, float]:
    """Median wall times of a() and b(), run alternately so that load on the machine hits both alike."""
    ta, tb = [], []
    for _ in range(n):
        for fn, ts in ((a, ta), (b, tb)):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return statistics.median(ta), statistics.median(tb)


def _check_target(benchmark) -> None:
    if benchmark.enabled:
        median = benchmark.stats.stats.median
        assert median < TARGET_S, f"distillation update took {median:.3f} s (target {TARGET_S} s)"


def test_distill_update_full_depth(benchmark, setup: _Setup) -> None:
    """Forward + loss + backward + Adam step, all 8 stages active (the worst case)."""
    loss = benchmark.pedantic(setup.update, args=(8,), rounds=5, warmup_rounds=1)
    assert torch.isfinite(torch.tensor(loss))
    _check_target(benchmark)


def test_distill_update_with_dropout(benchmark, setup: _Setup) -> None:
    """As in training: M' ~ U{1..8} each update (mean depth 4.5)."""
    torch.manual_seed(1)
    loss = benchmark.pedantic(setup.update, args=(None,), rounds=8, warmup_rounds=1)
    assert torch.isfinite(torch.tensor(loss))
    _check_target(benchmark)


def test_quantizer_share(benchmark, setup: _Setup) -> None:
    """The RVQ alone at depth 8: nearest codes, estimator, commitment, EMA update, and its backward."""
    benchmark.pedantic(setup.quantize, rounds=5, warmup_rounds=1)
    if benchmark.enabled:
        full, quant = _interleaved_medians(lambda: setup.update(8), setup.quantize)
        benchmark.extra_info.update(full_update_s=full, quantizer_s=quant, quantizer_share=quant / full)
        print(f"\nquantizer {quant * 1e3:.0f} ms of a {full * 1e3:.0f} ms update ({quant / full:.0%})")
        assert quant < full
