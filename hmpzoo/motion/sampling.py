"""Start-time sampling over all clips, adaptive to where episodes fail (mjlab/BeyondMimic scheme).

Every clip is cut into bins of `bin_s` seconds (the last one may be shorter).
The base probability of a bin is its clip's share (∝ weight × duration, or ∝
weight) split over the clip's bins by their length. With adaptive sampling on,
each `update` decays a per-bin failure EMA and adds the failures it reports;
a bin's score is max(smoothed EMA, uniform_ratio / num_bins) and its sampling
probability is ∝ base × score, so bins where episodes fail are drawn more often
while every bin keeps a floor.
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
        self.ema = torch.zeros(self.num_bins, device=d)  # (B,) failure EMA
        # bins k ahead that belong to the same clip, for the smoothing kernel
        self._ahead = [
            (k, (self.bin_start + k * per_bin) < frames[self.bin_clip].long()) for k in range(1, spec.kernel_size + 1)
        ]

    def bin_of(self, clip_ids: Tensor, frames: Tensor) -> Tensor:
        """Bin index (N,) of frames (N,) of clips (N,)."""
        b = torch.div(frames.clamp_min(0), self.frames_per_bin, rounding_mode="floor")
        b = torch.minimum(b, self.clip_num_bins[clip_ids] - 1)
        return self.clip_first_bin[clip_ids] + b

    def scores(self) -> Tensor:
        """(B,) max(smoothed failure EMA, uniform_ratio / B)."""
        s = self.ema.clone()
        for k, ok in self._ahead:
            nxt = torch.zeros_like(s)
            nxt[: self.num_bins - k] = self.ema[k:]
            s = s + (self.spec.kernel_lambda**k) * nxt * ok
        return s.clamp_min(self.spec.uniform_ratio / self.num_bins)

    def probabilities(self) -> Tensor:
        """(B,) sampling probability of each bin (sums to 1)."""
        if not self.spec.enabled:
            return self.base
        p = self.base * self.scores()
        return p / p.sum()

    def sample(self, draws: Draws) -> tuple[Tensor, Tensor]:
        """One start per env of `draws`: clip ids (n,) and frames (n,), a bin by probability then a frame
        uniformly in it."""
        bins = draws.choice(self.probabilities())
        u = draws.rand()
        offset = (u * self.bin_len[bins]).long().clamp_max(self.bin_len[bins] - 1)
        return self.bin_clip[bins], self.bin_start[bins] + offset

    def update(self, clip_ids: Tensor, frames: Tensor, failed: Tensor) -> None:
        """ema <- (1 - alpha) ema + alpha * (failures per bin); call once per env step with the
        episodes that ended (failed: bool (N,), False for time-outs); empty tensors still decay."""
        counts = torch.zeros(self.num_bins, device=self.device)
        if failed.numel():
            bins = self.bin_of(clip_ids, frames)[failed.bool()]
            counts.index_add_(0, bins, torch.ones_like(bins, dtype=counts.dtype))
        a = self.spec.alpha
        self.ema.mul_(1.0 - a).add_(a * counts)

    def entropy(self) -> float:
        """Entropy (nats) of the bin distribution: log(B) when uniform; lower when focused on failures."""
        p = self.probabilities().clamp_min(1e-12)
        return float(-(p * p.log()).sum())

    def clip_probabilities(self, bin_probabilities: Tensor | None = None) -> Tensor:
        """(C,) the share of starts each clip gets (its bins' probabilities summed; default: the current ones)."""
        p = self.probabilities() if bin_probabilities is None else bin_probabilities
        return torch.zeros(len(self.clip_num_bins), device=p.device, dtype=p.dtype).index_add_(0, self.bin_clip, p)

    def log_stats(self) -> dict[str, float]:
        """For the training log: the bin distribution's entropy relative to log(B) (1: uniform), and the share of
        starts of the clip that gets most of them now, beside its base share (how far adaptive sampling has
        moved the starts)."""
        now, base = self.clip_probabilities(), self.clip_probabilities(self.base)
        top = int(now.argmax())
        return {
            "sampling_entropy": self.entropy() / math.log(self.num_bins) if self.num_bins > 1 else 1.0,
            "sampling_top_clip_share": float(now[top]),
            "sampling_top_clip_base_share": float(base[top]),
        }
