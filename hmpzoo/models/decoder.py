"""The observation-injected action decoder D(p, eta, z_hat) of the HMP."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class InjectedDecoder(nn.Module):
    """MLP whose every hidden layer takes [previous layer, cond]; a linear head maps to actions.

    cond: [p, eta] (N, cond_dim); z: (N, latent_dim) -> (N, out_dim).
    Layer i: h_i = ELU(W_i [h_{i-1}, cond] + b_i), h_0 = z; output W_o h_L + b_o.
    Keys: hidden.{i}.weight/bias, out.weight/bias.
    """

    def __init__(self, latent_dim: int, cond_dim: int, hidden: tuple[int, ...], out_dim: int) -> None:
        super().__init__()
        if not hidden:
            raise ValueError("the decoder needs at least one hidden layer")
        dims = (latent_dim, *hidden)
        self.hidden = nn.ModuleList(nn.Linear(dims[i] + cond_dim, dims[i + 1]) for i in range(len(hidden)))
        self.out = nn.Linear(hidden[-1], out_dim)
        self.act = nn.ELU()

    def forward(self, cond: Tensor, z: Tensor) -> Tensor:
        """cond: (N, cond_dim), z: (N, latent_dim) -> (N, out_dim)."""
        h = z
        for layer in self.hidden:
            h = self.act(layer(torch.cat((h, cond), -1)))
        return self.out(h)
