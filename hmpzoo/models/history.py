"""Temporal-convolution encoder of the proprioceptive history p_{t-1..t-H} -> eta."""

from __future__ import annotations

from torch import Tensor, nn

from hmpzoo.models.config import HistoryEncoderSpec


class HistoryEncoder(nn.Module):
    """1-D convolutions over time, then a linear head: (N, H, dp) -> eta (N, out_dim)."""

    def __init__(self, obs_dim: int, spec: HistoryEncoderSpec) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in, t = obs_dim, spec.length
        for c in spec.channels:
            layers += [nn.Conv1d(c_in, c, spec.kernel), nn.ELU()]
            c_in, t = c, t - spec.kernel + 1
        if t < 1:
            raise ValueError(f"history of {spec.length} steps is too short for {len(spec.channels)} convolutions")
        self.conv = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c_in * t, spec.out_dim), nn.ELU())
        self.obs_dim, self.length, self.out_dim = obs_dim, spec.length, spec.out_dim

    def forward(self, history: Tensor) -> Tensor:
        """history: (N, H, dp), oldest first -> (N, out_dim)."""
        return self.head(self.conv(history.transpose(1, 2)))


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int | None, act: type[nn.Module] = nn.ELU) -> nn.Sequential:
    """Linear+activation layers; a last linear layer to out_dim when given."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), act()]
        in_dim = h
    if out_dim is not None:
        layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)
