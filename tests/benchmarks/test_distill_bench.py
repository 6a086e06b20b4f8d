"""One HMP distillation update of 8,192 samples (M = 8, K = 1024, d = 128) through `learn()`, and the quantizer's share.

The update is `hmpzoo.train.distill.learn` itself, with the real phase-2 spec (`specs/train/hmp_rt.yaml`: paper
sizes, loss weights, Adam at 5e-4, gradient clipping at 1.0) and `epochs=1 minibatches=1`, so that one call is
exactly one of the `epochs x minibatches` updates distillation runs per iteration: the minibatch gather
(`x[:, idx]`), `HMP.forward_train`, `distill_loss_from_output`, backward, the (no-op alone) gradient all-reduce,
`clip_grad_norm_`, the Adam step and the logged statistics (one device sync, as in training). The batch is
T = 8 consecutive steps of 1,024 envs, random inputs (the cost does not depend on them). The distillation
run's own minibatch is larger (24 steps x 1,024 envs at 4,096 envs and 4 minibatches).

    HMPZOO_BENCH_DEVICE=cuda pytest tests/benchmarks/test_distill_bench.py --benchmark-enable \\
        --benchmark-json $OUT/distill.json

    HMPZOO_BENCH_DEVICE   cpu | cuda (default cpu)
    HMPZOO_BENCH_ROUNDS   timed updates per test (default 5 on CPU, 30 on CUDA)
    HMPZOO_BENCH_THREADS  torch threads on CPU (default: every core; no physics runs beside this update)

Targets (issue 4): under 1 s an update on the 2-core CPU, under 20 ms on the H100; each is checked (median)
when benchmarks are enabled on its device. With benchmarks disabled (the default tier) each test runs its
body once on CPU, as a smoke test of the full path. Timings synchronise the device: every timed call ends
with `torch.cuda.synchronize()` (and `learn()` itself syncs once for its statistics).

Quantizer share: the RVQ alone at depth 8 (nearest codes, estimator, commitment, EMA update and its backward)
on a copy of the model's quantizer, fed the y of a real update, timed alternately with full-depth updates;
and, as a check, the quantizer's forward inside real updates (CUDA events or perf_counter around
`hmp.rvq`'s forward). Everything is written to the benchmark JSON's `extra_info`.
"""

from __future__ import annotations

import contextlib
import copy
import os
import statistics
import time
from pathlib import Path

import pytest
import torch

from hmpzoo.models.hmp import HMP
from hmpzoo.sim.bench import machine_info
from hmpzoo.specs.loader import load_spec
from hmpzoo.train.distill import Rollout, learn, make_optimizer
from hmpzoo.train.distill_config import DistillSpec
from hmpzoo.utils.devices import device_name

ROOT = Path(__file__).resolve().parents[2]
DEVICE = torch.device(os.environ.get("HMPZOO_BENCH_DEVICE", "cpu"))
CUDA = DEVICE.type == "cuda"
ROUNDS = int(os.environ.get("HMPZOO_BENCH_ROUNDS", "30" if CUDA else "5"))
THREADS = os.environ.get("HMPZOO_BENCH_THREADS", str(os.cpu_count() or 1))
T, ENVS = 8, 1024  # 8,192 samples: 8 consecutive steps of 1,024 envs
ITERATION = 100  # for the lambda_m schedule only
TARGET_S = 0.020 if CUDA else 1.0
MIB = 1 << 20


def _sync() -> None:
    if CUDA:
        torch.cuda.synchronize(DEVICE)


class _Setup:
    def __init__(self) -> None:
        self.spec = load_spec(DistillSpec, ROOT / "specs/train/hmp_rt.yaml", ["epochs=1", "minibatches=1"])
        h = self.spec.hmp
        torch.manual_seed(0)
        self.hmp = HMP(h.model_copy(deep=True)).to(DEVICE).train()  # its own spec: `full_depth` flips it
        self.opt = make_optimizer(self.hmp, self.spec)
        randn = lambda *shape: torch.randn(*shape, device=DEVICE)  # noqa: E731
        self.batch = Rollout(
            p=randn(T, ENVS, h.obs_dim),
            hist=randn(T, ENVS, h.history.length, h.obs_dim),
            m=randn(T, ENVS, h.motion_dim),
            a_exp=randn(T, ENVS, h.action_dim),
            done=torch.rand(T, ENVS, device=DEVICE) < 0.02,
        )
        grab = self.hmp.rvq.register_forward_pre_hook(self._grab_y)
        with self.full_depth():
            self.last = self.update()  # initialises all 8 codebooks and Adam's state; keeps the quantizer's input
        grab.remove()
        self.rvq = copy.deepcopy(self.hmp.rvq)  # the quantizer timed alone: the model's codebooks stay its own

    def _grab_y(self, _module, args) -> None:
        self.y = args[0].detach().clone()

    @contextlib.contextmanager
    def full_depth(self):
        """No quantizer dropout: every update uses all M stages (what `rvq.dropout: false` would build)."""
        rvq_spec = self.hmp.rvq.spec
        before, rvq_spec.dropout = rvq_spec.dropout, False
        try:
            yield
        finally:
            rvq_spec.dropout = before

    def update(self) -> dict[str, float]:
        """One update through `learn()`; returns its logged statistics."""
        stats = learn(self.hmp, self.opt, self.batch, ITERATION, self.spec)
        _sync()
        self.last = stats
        return stats

    def quantize(self) -> None:
        y = self.y.clone().requires_grad_(True)
        out = self.rvq(y, depth=self.spec.hmp.rvq.stages)
        (out.yhat.sum() + out.commit_loss).backward()
        _sync()


@pytest.fixture(scope="module")
def setup():
    threads = torch.get_num_threads()
    if THREADS and not CUDA:
        torch.set_num_threads(int(THREADS))
    yield _Setup()
    torch.set_num_threads(threads)


def _interleaved_medians(a, b, n: int) -> tuple[float, float]:
    """Median wall times of a() and b() (each ends synchronised), run alternately so that load hits both alike."""
    ta, tb = [], []
    for _ in range(n):
        for fn, ts in ((a, ta), (b, tb)):
            _sync()
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return statistics.median(ta), statistics.median(tb)


class _ForwardTimer:
    """Wall time of a module's forward inside whatever runs it: CUDA events on CUDA, perf_counter on CPU."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.spans: list = []
        self._handles = [module.register_forward_pre_hook(self._pre), module.register_forward_hook(self._post)]

    def _pre(self, *_):
        if CUDA:
            self._start = torch.cuda.Event(enable_timing=True)
            self._start.record()
        else:
            self._start = time.perf_counter()

    def _post(self, *_):
        if CUDA:
            end = torch.cuda.Event(enable_timing=True)
            end.record()
            self.spans.append((self._start, end))
        else:
            self.spans.append(time.perf_counter() - self._start)

    def seconds(self) -> list[float]:
        _sync()
        return [s.elapsed_time(e) / 1e3 for s, e in self.spans] if CUDA else list(self.spans)

    def remove(self) -> None:
        for h in self._handles:
            h.remove()


def _info(benchmark, setup: _Setup, peak: int | None) -> None:
    """Device, sizes and (when enabled) the median in ms, into the benchmark JSON."""
    s = setup.spec
    benchmark.extra_info.update(
        device=str(DEVICE),
        device_name=device_name(DEVICE),
        torch_threads=torch.get_num_threads(),
        samples=T * ENVS,
        T=T,
        envs=ENVS,
        stages=s.hmp.rvq.stages,
        codes=s.hmp.rvq.codes,
        dim=s.hmp.rvq.dim,
        estimator=s.hmp.rvq.estimator,
        max_grad_norm=s.max_grad_norm,
        target_ms=TARGET_S * 1e3,
        last_update={k: setup.last[k] for k in ("loss_total", "depth", "quant_error", "perplexity_mean")},
        machine=machine_info(str(DEVICE)),
    )
    if peak is not None:
        benchmark.extra_info["peak_cuda_mib"] = peak / MIB
    if benchmark.enabled:
        st = benchmark.stats.stats
        benchmark.extra_info.update(median_ms=st.median * 1e3, min_ms=st.min * 1e3, rounds=st.rounds)


def _peak_start() -> None:
    if CUDA:
        _sync()
        torch.cuda.reset_peak_memory_stats(DEVICE)


def _peak() -> int | None:
    return torch.cuda.max_memory_allocated(DEVICE) if CUDA else None


def _check_target(benchmark) -> None:
    if benchmark.enabled:
        median = benchmark.stats.stats.median
        assert median < TARGET_S, (
            f"distillation update took {median * 1e3:.1f} ms on {device_name(DEVICE)} (target {TARGET_S * 1e3:.0f} ms)"
        )


def test_distill_update_full_depth(benchmark, setup: _Setup) -> None:
    """One `learn()` update, all 8 stages active (the worst case)."""
    _peak_start()
    with setup.full_depth():
        stats = benchmark.pedantic(setup.update, rounds=ROUNDS, warmup_rounds=2 if CUDA else 1)
    _info(benchmark, setup, _peak())
    assert stats["depth"] == setup.spec.hmp.rvq.stages
    assert torch.isfinite(torch.tensor(stats["loss_total"]))
    _check_target(benchmark)


def test_distill_update_with_dropout(benchmark, setup: _Setup) -> None:
    """As in training: M' ~ U{1..8} each update (mean depth 4.5)."""
    torch.manual_seed(1)
    _peak_start()
    stats = benchmark.pedantic(setup.update, rounds=max(ROUNDS, 8), warmup_rounds=1)
    _info(benchmark, setup, _peak())
    assert 1 <= stats["depth"] <= setup.spec.hmp.rvq.stages
    assert torch.isfinite(torch.tensor(stats["loss_total"]))
    _check_target(benchmark)


def test_quantizer_share(benchmark, setup: _Setup) -> None:
    """The RVQ alone at depth 8 (forward, EMA update, backward), and its share of a full-depth update."""
    _peak_start()
    benchmark.pedantic(setup.quantize, rounds=ROUNDS, warmup_rounds=1)
    _info(benchmark, setup, _peak())
    if not benchmark.enabled:
        return
    with setup.full_depth():
        full, quant = _interleaved_medians(setup.update, setup.quantize, ROUNDS)
        timer = _ForwardTimer(setup.hmp.rvq)
        try:
            for _ in range(ROUNDS):
                setup.update()
            fwd = statistics.median(timer.seconds())
        finally:
            timer.remove()
    benchmark.extra_info.update(
        full_update_ms=full * 1e3,
        quantizer_ms=quant * 1e3,
        quantizer_share=quant / full,
        quantizer_forward_in_update_ms=fwd * 1e3,
        quantizer_forward_share=fwd / full,
    )
    print(f"\n{device_name(DEVICE)}: quantizer {quant * 1e3:.1f} ms of a {full * 1e3:.1f} ms update "
          f"({quant / full:.0%}); its forward inside the update {fwd * 1e3:.1f} ms ({fwd / full:.0%})")  # fmt: skip
    assert quant < full
