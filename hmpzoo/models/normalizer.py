"""Running per-feature normalisation of observations, stored with the model it feeds."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hmpzoo import distributed


class RunningNorm(nn.Module):
    """(..., D) -> (x - mean) / sqrt(var + eps), statistics from every batch seen by `update`.

    Buffers: mean (D,) float32, var (D,) float32 (population variance), count () int64.
    The combination of batch moments is Chan et al.'s parallel update, so the result
    does not depend on how the data were split into batches (up to rounding).
    `synchronized` (distillation under torchrun): each update folds in the moments of the
    batch of all ranks together (every rank must call `update` with the same number of
    rows, > 0), so the statistics stay identical across ranks.
    """

    synchronized: bool = False

    def __init__(self, dim: int, eps: float = 1e-2) -> None:
        super().__init__()
        self.dim, self.eps = dim, eps
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Fold a batch x (..., D) into the statistics."""
        x = x.detach().reshape(-1, self.dim).to(self.mean.dtype)
        n = x.shape[0]
        if n == 0:
            return
        b_mean = x.mean(0)
        b_var = x.var(0, unbiased=False)
        if self.synchronized and distributed.is_initialized():
            n, b_mean, b_var = _global_moments(n, b_mean, b_var)
        total = self.count + n
        w = n / total.to(self.mean.dtype)
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta.pow(2) * self.count * w
        self.mean += delta * w
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: Tensor) -> Tensor:
        """x: (..., D) -> same shape, normalised."""
        return (x - self.mean.to(x.dtype)) * torch.rsqrt(self.var.to(x.dtype) + self.eps)


def _global_moments(n: int, mean: Tensor, var: Tensor) -> tuple[int, Tensor, Tensor]:
    """(rows, mean (D,), population variance (D,)) of the union of every rank's batch, from each rank's own."""
    head = torch.cat((mean.new_tensor([float(n)]), mean * n))
    distributed.all_reduce_sum_(head)
    n_all = int(round(float(head[0])))
    g_mean = head[1:] / n_all
    m2 = distributed.all_reduce_sum_(n * (var + (mean - g_mean).pow(2)))
    return n_all, g_mean, m2 / n_all
