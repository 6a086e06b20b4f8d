"""Per-env random streams: independent of the batch, uniform, and reproducible."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hmpzoo.envs.random import EnvRandom, _mul32, fmix32


def _fmix32_reference(x: int) -> int:
    """MurMur3's fmix32 in Python integers (the published algorithm)."""
    x ^= x >> 16
    x = (x * 0x85EBCA6B) & 0xFFFFFFFF
    x ^= x >> 13
    x = (x * 0xC2B2AE35) & 0xFFFFFFFF
    return x ^ (x >> 16)


def test_hash_matches_murmur3_and_never_overflows() -> None:
    xs = [0, 1, 2, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0xDEADBEEF, 123456789]
    got = fmix32(torch.tensor(xs, dtype=torch.long)).tolist()
    assert got == [_fmix32_reference(x) for x in xs]
    assert got[1] == 0x514E28B7  # a published test vector of fmix32
    big = torch.tensor([0xFFFFFFFF], dtype=torch.long)
    assert _mul32(big, 0xFFFFFFFF).item() == (0xFFFFFFFF * 0xFFFFFFFF) & 0xFFFFFFFF


def test_an_envs_draws_do_not_depend_on_the_other_envs() -> None:
    # one batch of 6 envs where envs reset at different steps, against env 4 alone as the only env of a
    # shard whose global offset is 4
    batch, alone = EnvRandom(7, 6), EnvRandom(7, 1, env_offset=4)
    seen, own = [], []
    for ids in ([0, 1, 2, 3, 4, 5], [4], [1, 2], [2, 4, 5], [4]):
        u = batch.draws(torch.tensor(ids)).rand(5)
        if 4 in ids:
            seen.append(u[ids.index(4)])
            own.append(alone.all().rand(5)[0])
    assert torch.equal(torch.stack(seen), torch.stack(own))
    assert batch.counters.tolist() == [1, 2, 3, 1, 4, 2]


def test_streams_differ_by_env_seed_and_draw() -> None:
    a = EnvRandom(0, 3).all().rand(4)
    b = EnvRandom(1, 3).all().rand(4)
    assert not torch.equal(a[0], a[1]) and not torch.equal(a, b)
    rng = EnvRandom(0, 3)
    first, second = rng.all().rand(4), rng.all().rand(4)
    assert torch.equal(first, a) and not torch.equal(first, second)
    rng.counters.fill_(1)
    assert torch.equal(rng.all().rand(4), second)  # the counters are the whole state
    assert not torch.equal(EnvRandom(-1, 3).all().rand(4), a)  # negative seeds are seeds of their own
    assert not torch.equal(EnvRandom(1 << 32, 3).all().rand(4), b)


def test_draws_are_uniform_and_in_range() -> None:
    d = EnvRandom(3, 20000).all()
    u = d.rand(8).numpy()
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.005 and abs(u.var() - 1 / 12) < 0.002
    hist = np.histogram(u[:, 3], bins=10, range=(0, 1))[0]
    assert (np.abs(hist - 2000) < 5 * math.sqrt(2000)).all()
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.03  # elements of one draw are not correlated
    x = d.uniform((-1.0, 2.0), (1.0, 3.0))
    assert x.shape == (20000, 2) and (x[:, 0] >= -1).all() and (x[:, 1] >= 2).all() and (x[:, 1] < 3).all()
    assert d.uniform(0.5, 1.5, 29).shape == (20000, 29) and d.uniform(0.5, 1.5).shape == (20000,)
    k = d.randint(3)
    assert set(k.tolist()) == {0, 1, 2} and abs((k == 2).float().mean().item() - 1 / 3) < 0.02
    assert abs(d.bernoulli(0.25).float().mean().item() - 0.25) < 0.02


def test_choice_follows_the_probabilities_and_skips_zero_bins() -> None:
    p = torch.tensor([0.0, 3.0, 0.0, 1.0, 0.0])
    i = EnvRandom(0, 40000).all().choice(p)
    counts = torch.bincount(i, minlength=5)
    assert counts[[0, 2, 4]].sum() == 0
    assert counts[1].item() / 40000 == pytest.approx(0.75, abs=0.01)


def test_subset_draws_for_the_masked_envs_only() -> None:
    rng = EnvRandom(0, 4)
    d = rng.all()
    sub = d.subset(torch.tensor([True, False, True, False]))
    assert sub.n == 2 and sub.rand(3).shape == (2, 3)
    assert rng.counters.tolist() == [1, 0, 1, 0]


def test_choice_draws_53_bit_uniforms() -> None:
    """`choice` inverts the CDF at a float64 uniform: bins far below 2^-24 keep their share."""
    u = EnvRandom(5, 100000).rand53(torch.arange(100000))
    assert u.dtype == torch.float64 and float(u.min()) >= 0.0 and float(u.max()) < 1.0
    assert (u * (1 << 24) % 1 != 0).float().mean() > 0.99  # more than 24 bits


def test_the_shared_stream_draws_the_same_shapes() -> None:
    rng = EnvRandom(0, 8, per_env=False)
    d = rng.draws(torch.tensor([1, 3, 5]))
    assert d.rand(4).shape == (3, 4) and d.uniform((0.0, 1.0), (1.0, 2.0)).shape == (3, 2)
    assert d.choice(torch.tensor([0.0, 1.0])).tolist() == [1, 1, 1] and d.randint(2).shape == (3,)
    again = EnvRandom(0, 8, per_env=False).draws(torch.tensor([1, 3, 5])).rand(4)
    assert torch.equal(again, EnvRandom(0, 8, per_env=False).draws(torch.tensor([1, 3, 5])).rand(4))
