"""Per-env random streams: every env draws from its own counter-based stream, keyed by its global index.

A draw for env e is a hash of (seed, e, how many draws e has made so far, element index), so the numbers an
env receives do not depend on which other envs exist, which of them reset at the same step, or how the
batch is split across processes. That is what lets a sharded evaluation (torchrun: rank r owns global envs
r * n .. r * n + n - 1, `env_offset = r * n`) equal the one-process run with the same seed row for row, and
what makes the draws the same on the CPU and the GPU.

The hash is MurMur3's 32-bit finaliser (a bijection with full avalanche) applied in three rounds:
    key_e   = fmix(fmix(seed) ^ e)                     once per env
    s       = fmix(key_e ^ fmix(counter_e))            once per env and draw
    h_j     = fmix(s + j * 0x9E3779B9)                  element j of the draw
and a uniform float is the top 24 bits of h_j times 2^-24, in [0, 1), exact in float32. All arithmetic is
int64 holding values below 2^32; products are split so that none exceeds 2^63 (no signed overflow).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from hmpzoo.utils.tensors import const

_MASK = 0xFFFFFFFF
_GOLDEN = 0x9E3779B9


def _mul32(x: Tensor, c: int) -> Tensor:
    """(x * c) mod 2^32 for x in [0, 2^32) and a 32-bit constant c; intermediates stay below 2^48."""
    return (x * (c & 0xFFFF) + (((x * (c >> 16)) & 0xFFFF) << 16)) & _MASK


def fmix32(x: Tensor) -> Tensor:
    """MurMur3's finaliser on int64 tensors holding uint32 values; same shape."""
    x = x ^ (x >> 16)
    x = _mul32(x, 0x85EBCA6B)
    x = x ^ (x >> 13)
    x = _mul32(x, 0xC2B2AE35)
    return x ^ (x >> 16)


class EnvRandom:
    """Random streams of `num_envs` envs with global indices env_offset .. env_offset + num_envs - 1.

    `draws(env_ids)` binds a set of local envs; each call on it advances each of those envs' counters by
    one, whatever the number of values it returns for the env. `state_dict` holds the counters.
    """

    def __init__(self, seed: int, num_envs: int, device: torch.device | str = "cpu", env_offset: int = 0) -> None:
        self.seed, self.num_envs, self.env_offset, self.device = seed, num_envs, env_offset, torch.device(device)
        seed_t = torch.tensor([(seed & _MASK) ^ ((seed >> 32) & _MASK)], dtype=torch.long, device=self.device)
        global_ids = torch.arange(env_offset, env_offset + num_envs, device=self.device) & _MASK
        self.keys = fmix32(fmix32(seed_t) ^ global_ids)  # (N,)
        self.counters = torch.zeros(num_envs, dtype=torch.long, device=self.device)  # (N,)

    def draws(self, env_ids: Tensor) -> Draws:
        """The draws of local envs `env_ids` (n,) long."""
        return Draws(self, env_ids)

    def all(self) -> Draws:
        """The draws of every env, in order."""
        return Draws(self, torch.arange(self.num_envs, device=self.device))

    def uniform_bits(self, env_ids: Tensor, k: int) -> Tensor:
        """(n, k) floats in [0, 1): the next draw of each env in `env_ids`; advances their counters."""
        c = self.counters[env_ids]
        self.counters[env_ids] = c + 1
        s = fmix32(self.keys[env_ids] ^ fmix32(c & _MASK))  # (n,)
        j = torch.arange(k, device=self.device) * _GOLDEN  # (k,)
        h = fmix32((s.unsqueeze(-1) + j) & _MASK)  # (n, k)
        return (h >> 8).to(torch.float32) * (1.0 / (1 << 24))

    def state_dict(self) -> dict[str, Tensor]:
        return {"counters": self.counters.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.counters.copy_(state["counters"])


class Draws:
    """Draws for one set of envs: every method returns one row per env (n, ...) and is one draw of each."""

    def __init__(self, rng: EnvRandom, env_ids: Tensor) -> None:
        self.rng, self.env_ids = rng, env_ids
        self.n, self.device = env_ids.numel(), rng.device

    def rand(self, k: int | None = None) -> Tensor:
        """(n,) or (n, k) uniform in [0, 1)."""
        u = self.rng.uniform_bits(self.env_ids, k or 1)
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
        """(n,) long indices drawn by `probabilities` (B,) (need not be normalised): the inverse CDF."""
        cdf = probabilities.double().cumsum(0)
        i = torch.searchsorted(cdf, self.rand().double() * cdf[-1], right=True)
        return i.clamp_max(probabilities.numel() - 1)

    def subset(self, mask: Tensor) -> Draws:
        """The draws of the envs where mask (n,) bool is True."""
        return Draws(self.rng, self.env_ids[mask])
