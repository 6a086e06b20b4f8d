"""Random draws of a batch of envs: per-env counter-based streams (evaluation) or one shared stream (training).

Per-env streams (`per_env=True`). A draw for env e is a hash of (seed, e, how many draws e has made so far,
element index), so the numbers an env receives do not depend on which other envs exist, which of them reset
at the same step, or how the batch is split across processes. That is what lets a sharded evaluation
(torchrun: rank r owns global envs r * n .. r * n + n - 1, `env_offset = r * n`) equal the one-process run
with the same seed row for row, what makes the draws the same on the CPU and the GPU, and what gives every
policy the same commands up to its first fall. The hash is MurMur3's 32-bit finaliser (a bijection with full
avalanche):
    key_e   = fmix(fmix(fmix(seed_lo) ^ seed_hi) ^ e)     once per env
    s       = fmix(key_e ^ (counter_e * 0x9E3779B9))      once per env and draw
    h_j     = fmix(s + j * 0x9E3779B9)                     element j of the draw
A float32 uniform is the top 24 bits of h_j times 2^-24 (exact), a float64 one (`rand53`) 53 bits of two
elements. Arithmetic is int64 holding values below 2^32, multiplied so that no product reaches 2^63. About 30
small kernels a draw: on a GPU that is most of the cost, which is why training does not use them.

One shared stream (`per_env=False`): one torch.Generator for the batch, one kernel a draw. An env's numbers
then depend on the batch (which envs reset together); training needs no more than that.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from hmpzoo.utils.tensors import const

_MASK = 0xFFFFFFFF
_GOLDEN = 0x9E3779B9


def _mul32(x: Tensor, c: int) -> Tensor:
    """(x * c) mod 2^32 for x in [0, 2^32): a c >= 2^31 is used as c - 2^32 (the same residue), so that
    |x * c| < 2^63 and int64 never overflows."""
    return (x * (c - (1 << 32) if c >= 1 << 31 else c)) & _MASK


def fmix32(x: Tensor) -> Tensor:
    """MurMur3's finaliser on int64 tensors holding uint32 values; same shape."""
    x = x ^ (x >> 16)
    x = _mul32(x, 0x85EBCA6B)
    x = x ^ (x >> 13)
    x = _mul32(x, 0xC2B2AE35)
    return x ^ (x >> 16)


class EnvRandom:
    """The random draws of `num_envs` envs (global indices env_offset .. env_offset + num_envs - 1).

    `draws(env_ids)` binds a set of distinct local envs; each call on it is one draw of each of them (one
    step of each env's counter with per-env streams, whatever the number of values it returns).
    """

    def __init__(self, seed: int, num_envs: int, device: torch.device | str = "cpu", env_offset: int = 0,
                 per_env: bool = True) -> None:  # fmt: skip
        self.device, self.per_env = torch.device(device), per_env
        self._all = torch.arange(num_envs, device=self.device)
        if per_env:
            lo, hi = (
                torch.tensor([x], dtype=torch.long, device=self.device) for x in (seed & _MASK, (seed >> 32) & _MASK)
            )
            global_ids = (self._all + env_offset) & _MASK
            self.keys = fmix32(fmix32(fmix32(lo) ^ hi) ^ global_ids)  # (N,)
            self.counters = torch.zeros(num_envs, dtype=torch.long, device=self.device)  # (N,)
        else:
            self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def draws(self, env_ids: Tensor) -> Draws:
        """The draws of distinct local envs `env_ids` (n,) long."""
        return Draws(self, env_ids)

    def all(self) -> Draws:
        """The draws of every env, in order."""
        return Draws(self, self._all)

    def rand(self, env_ids: Tensor, k: int) -> Tensor:
        """(n, k) float32 uniform in [0, 1): the next draw of each env in `env_ids`."""
        if not self.per_env:
            return torch.rand(env_ids.numel(), k, generator=self.generator, device=self.device)
        return (self._bits(env_ids, k) >> 8).to(torch.float32) * (1.0 / (1 << 24))

    def rand53(self, env_ids: Tensor) -> Tensor:
        """(n,) float64 uniform in [0, 1) with 53 random bits: the next draw of each env in `env_ids`."""
        if not self.per_env:
            return torch.rand(env_ids.numel(), generator=self.generator, device=self.device, dtype=torch.float64)
        h = self._bits(env_ids, 2)
        return ((h[:, 0] >> 5) * (1 << 26) + (h[:, 1] >> 6)).to(torch.float64) * (1.0 / (1 << 53))

    def _bits(self, env_ids: Tensor, k: int) -> Tensor:
        """(n, k) int64 hashes in [0, 2^32) of the envs' next draw; advances their counters."""
        every = env_ids is self._all
        c = self.counters if every else self.counters[env_ids]
        s = fmix32((self.keys if every else self.keys[env_ids]) ^ _mul32(c & _MASK, _GOLDEN))  # (n,)
        if every:
            self.counters += 1
        else:
            self.counters[env_ids] = c + 1
        j = const(tuple(j * _GOLDEN & _MASK for j in range(k)), self.device, torch.long)  # (k,)
        return fmix32((s.unsqueeze(-1) + j) & _MASK)


class Draws:
    """Draws for one set of envs: every method returns one row per env (n, ...) and is one draw of each."""

    def __init__(self, rng: EnvRandom, env_ids: Tensor) -> None:
        self.rng, self.env_ids = rng, env_ids
        self.n, self.device = env_ids.numel(), rng.device

    def rand(self, k: int | None = None) -> Tensor:
        """(n,) or (n, k) uniform in [0, 1)."""
        u = self.rng.rand(self.env_ids, 1 if k is None else k)
        return u.squeeze(-1) if k is None else u

    def uniform(self, lo: float | Sequence[float], hi: float | Sequence[float], k: int | None = None) -> Tensor:
        """(n,) uniform in [lo, hi) for scalars; (n, k) with column j in [lo[j], hi[j]) for sequences of k
        bounds; (n, k) with one scalar range for all k columns."""
        if isinstance(lo, (int, float)) and isinstance(hi, (int, float)):
            return lo + (hi - lo) * self.rand(k)
        lo_t, hi_t = const(tuple(lo), self.device), const(tuple(hi), self.device)
        return lo_t + (hi_t - lo_t) * self.rand(len(lo_t))

    def bernoulli(self, p: float) -> Tensor:
        """(n,) bool, True with probability p."""
        return self.rand() < p

    def randint(self, high: int) -> Tensor:
        """(n,) long uniform in 0 .. high - 1."""
        return (self.rand() * high).long().clamp_max(high - 1)

    def choice(self, probabilities: Tensor) -> Tensor:
        """(n,) long indices drawn by `probabilities` (B,) >= 0 with a positive sum (need not be normalised):
        the inverse CDF at a 53-bit uniform, so that bins of probability down to ~1e-16 keep their share."""
        cdf = probabilities.double().cumsum(0)
        i = torch.searchsorted(cdf, self.rng.rand53(self.env_ids) * cdf[-1], right=True)
        return i.clamp_max(probabilities.numel() - 1)

    def subset(self, mask: Tensor) -> Draws:
        """The draws of the envs where mask (n,) bool is True."""
        return Draws(self.rng, self.env_ids[mask])
