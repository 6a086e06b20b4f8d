"""Start-time sampling over all clips, adaptive to where episodes fail (after mjlab/BeyondMimic).

Every clip is cut into bins of `bin_s` seconds (the last one may be shorter).
The base probability of a bin is its clip's share (∝ weight × duration, or ∝
weight) split over the clip's bins by their length. With adaptive sampling on,
a bin is scored by its failure rate: an EMA of the failures that happen in it
over an EMA of the env-steps spent in it (`observe` decays both once per env
step and counts where every env is; `update` adds the failures of the episodes
that end). The sampling probability is a mixture,

    p_b = (1 - u) · base_b · rate~_b / sum_c base_c · rate~_c  +  u · base_b,     u = uniform_ratio,

rate~ the rate smoothed over the next `kernel_size` bins of the same clip (base alone while no bin has failed).

Why a rate, not mjlab's EMA of failure counts: a count grows with how often a bin is drawn, so across many
clips the counts feed on themselves (mass flows to one clip and stays there: in the expert run of 2026-12-12,
98.7% of the starts went to the fall-and-get-up clip, 25.8% of the set's duration, after 1,054 iterations). A
rate does not depend on how often its bin is drawn, and the mixture keeps u of the starts on the base.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from hmpzoo.motion.config import AdaptiveSamplingSpec

if TYPE_CHECKING:
    from hmpzoo.envs.random import Draws


class BinSampler:
    """Bins over clips with frame counts `num_frames` (C,) at `fps`; `clip_weight` (C,) already includes
    duration if sampling is uniform in time."""

    def __init__(
        self,
        num_frames: Tensor,
        fps: float,
        clip_weight: Tensor,
        spec: AdaptiveSamplingSpec,
        device: torch.device | str = "cpu",
    ) -> None:
        self.spec = spec
        self.device = torch.device(device)
        per_bin = max(1, int(round(spec.bin_s * fps)))
        self.frames_per_bin = per_bin
        counts = [math.ceil(int(t) / per_bin) for t in num_frames.tolist()]
        clip_of, start, length = [], [], []
        for c, (t, nb) in enumerate(zip(num_frames.tolist(), counts, strict=True)):
            for b in range(nb):
                clip_of.append(c)
                start.append(b * per_bin)
                length.append(min(per_bin, int(t) - b * per_bin))
        d = self.device
        self.bin_clip = torch.tensor(clip_of, dtype=torch.long, device=d)  # (B,)
        self.bin_start = torch.tensor(start, dtype=torch.long, device=d)  # (B,) first frame in the clip
        self.bin_len = torch.tensor(length, dtype=torch.long, device=d)  # (B,) frames
        self.clip_first_bin = torch.tensor([0, *counts[:-1]], dtype=torch.long, device=d).cumsum(0)  # (C,)
        self.clip_num_bins = torch.tensor(counts, dtype=torch.long, device=d)  # (C,)
        self.num_bins = len(clip_of)
        w = clip_weight.to(d, torch.float64)
        share = w / w.sum()
        frames = num_frames.to(d, torch.float64)
        self.base = (share[self.bin_clip] * self.bin_len / frames[self.bin_clip]).float()  # (B,) sums to 1
        self.fail_ema = torch.zeros(self.num_bins, device=d)  # (B,) failures a step, EMA
        self.visit_ema = torch.zeros(self.num_bins, device=d)  # (B,) env-steps spent in the bin a step, EMA
        # bins k ahead that belong to the same clip, for the smoothing kernel
        self._ahead = [
            (k, (self.bin_start + k * per_bin) < frames[self.bin_clip].long()) for k in range(1, spec.kernel_size + 1)
        ]

    def bin_of(self, clip_ids: Tensor, frames: Tensor) -> Tensor:
        """Bin index (N,) of frames (N,) of clips (N,)."""
        b = torch.div(frames.clamp_min(0), self.frames_per_bin, rounding_mode="floor")
        b = torch.minimum(b, self.clip_num_bins[clip_ids] - 1)
        return self.clip_first_bin[clip_ids] + b

    def rates(self) -> Tensor:
        """(B,) failures per env-step spent in each bin (EMAs), 0 where no env has been."""
        return torch.where(self.visit_ema > 0, self.fail_ema / self.visit_ema.clamp_min(1e-30), 0.0)

    def scores(self) -> Tensor:
        """(B,) the failure rate plus lambda^k times that of the k-th next bin of the same clip, k <= kernel_size."""
        r = self.rates()
        s = r.clone()
        for k, ok in self._ahead:
            nxt = torch.zeros_like(s)
            nxt[: self.num_bins - k] = r[k:]
            s = s + (self.spec.kernel_lambda**k) * nxt * ok
        return s

    def probabilities(self) -> Tensor:
        """(B,) sampling probability of each bin (sums to 1): the mixture of the module docstring."""
        if not self.spec.enabled:
            return self.base
        w = self.base * self.scores()
        total = w.sum()
        adaptive = torch.where(total > 0, w / total.clamp_min(1e-30), self.base)  # no host sync
        u = self.spec.uniform_ratio
        return (1.0 - u) * adaptive + u * self.base

    def sample(self, draws: Draws) -> tuple[Tensor, Tensor]:
        """One start per env of `draws`: clip ids (n,) and frames (n,), a bin by probability then a frame
        uniformly in it."""
        bins = draws.choice(self.probabilities())
        u = draws.rand()
        offset = (u * self.bin_len[bins]).long().clamp_max(self.bin_len[bins] - 1)
        return self.bin_clip[bins], self.bin_start[bins] + offset

    def observe(self, clip_ids: Tensor, frames: Tensor) -> None:
        """Once per env step, with every env's clip (N,) and frame (N,): decay both EMAs, count the env-steps
        spent in each bin."""
        a = self.spec.alpha
        visits = torch.zeros(self.num_bins, device=self.device).index_add_(
            0, self.bin_of(clip_ids, frames), torch.ones_like(frames, dtype=torch.float32)
        )
        self.fail_ema.mul_(1.0 - a)
        self.visit_ema.mul_(1.0 - a).add_(a * visits)

    def update(self, clip_ids: Tensor, frames: Tensor, failed: Tensor) -> None:
        """Add the failures of the episodes that ended this step (clip ids, frames at the end, failed: bool (N,),
        False for time-outs) to the bins they ended in; `observe` decays."""
        if failed.numel():
            bins = self.bin_of(clip_ids, frames)[failed.bool()]
            self.fail_ema.index_add_(0, bins, torch.full_like(bins, self.spec.alpha, dtype=self.fail_ema.dtype))

    def clip_probabilities(self, bin_probabilities: Tensor | None = None) -> Tensor:
        """(C,) the share of starts each clip gets (its bins' probabilities summed; default: the current ones)."""
        p = self.probabilities() if bin_probabilities is None else bin_probabilities
        return torch.zeros(len(self.clip_num_bins), device=p.device, dtype=p.dtype).index_add_(0, self.bin_clip, p)

    def report(self, clip_names: tuple[str, ...], fps: float) -> tuple[list[dict], list[dict]]:
        """Where the starts go and why, from the current EMAs: one row per bin (clip, its time span in s, failures
        per 1,000 env-steps spent there, share of starts now and at base) and one per clip (the same shares, its
        highest bin rate). Shares are fractions (each list sums to 1)."""
        p, rate = self.probabilities().double().cpu(), self.rates().double().cpu()
        base = self.base.double().cpu()
        visited = (self.visit_ema > 0).cpu()
        bins = []
        for b in range(self.num_bins):
            start, length = int(self.bin_start[b]), int(self.bin_len[b])
            bins.append({"clip": clip_names[int(self.bin_clip[b])], "start_s": start / fps,
                         "end_s": (start + length) / fps,
                         "failures_per_1000_steps": 1e3 * float(rate[b]) if visited[b] else math.nan,
                         "start_share": float(p[b]), "base_share": float(base[b])})  # fmt: skip
        now, at_base = self.clip_probabilities(p), self.clip_probabilities(base)
        clips = []
        for c, name in enumerate(clip_names):
            first, n = int(self.clip_first_bin[c]), int(self.clip_num_bins[c])
            rates = [r["failures_per_1000_steps"] for r in bins[first : first + n]]
            seen = [r for r in rates if not math.isnan(r)]
            clips.append({"clip": name, "start_share": float(now[c]), "base_share": float(at_base[c]),
                          "max_failures_per_1000_steps": max(seen) if seen else math.nan})  # fmt: skip
        return bins, clips

    def state_dict(self) -> dict[str, Tensor]:
        """The EMAs per bin (B,) of failures and of env-steps spent there: what a resumed run carries over."""
        return {"bin_failure_ema": self.fail_ema, "bin_visit_ema": self.visit_ema}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Copy saved EMAs in; ValueError if one is missing or has another bin count (another motion set)."""
        for key, mine in self.state_dict().items():
            if key not in state:
                raise ValueError(f"{key}: not in the saved state (saved before the sampler kept it)")
            saved = state[key]
            if saved.shape != mine.shape:
                raise ValueError(f"{key}: saved shape {tuple(saved.shape)}, the motion set has "
                                 f"{tuple(mine.shape)} bins (another motion set?)")  # fmt: skip
            mine.copy_(saved)

    def log_stats(self) -> dict[str, float]:
        """For the training log: the entropy of the bin distribution relative to log(B) (1: uniform; lower when
        focused on failures), and the share of starts of the clip that gets most of them now, beside its base
        share (how far adaptive sampling has moved the starts)."""
        p = self.probabilities()
        now, base = self.clip_probabilities(p), self.clip_probabilities(self.base)
        top = int(now.argmax())
        entropy = float(-(p * p.clamp_min(1e-12).log()).sum())
        return {
            "sampling_entropy": entropy / math.log(self.num_bins) if self.num_bins > 1 else 1.0,
            "sampling_top_clip_share": float(now[top]),
            "sampling_top_clip_base_share": float(base[top]),
        }
