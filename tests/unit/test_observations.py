"""The history buffer and the noise model of p_t."""

from __future__ import annotations

import torch

from hmpzoo.envs.config import NoiseSpec
from hmpzoo.tasks.observations import PROPRIO_DIM, History, add_noise, noise_scale


def test_history_order_and_per_env_reset() -> None:
    h = History(num_envs=3, length=4, dim=2)
    for t in range(1, 6):
        h.push(torch.full((3, 2), float(t)))
    assert h.get()[:, :, 0].tolist() == [[2, 3, 4, 5]] * 3  # oldest first, last 4 kept
    h.reset(torch.tensor([1]))
    assert h.get()[1].abs().sum() == 0 and h.get()[0, -1, 0] == 5 and h.get()[2, 0, 0] == 2
    h.push(torch.full((3, 2), 6.0))
    assert h.get()[1, :, 0].tolist() == [0, 0, 0, 6]


def test_noise_is_bounded_and_spares_the_action() -> None:
    scale = noise_scale(NoiseSpec())
    assert scale.shape == (PROPRIO_DIM,) and (scale[-29:] == 0).all()
    p = torch.zeros(10000, PROPRIO_DIM)
    noisy = add_noise(p, scale, torch.rand(p.shape, generator=torch.Generator().manual_seed(0)))
    assert (noisy.abs() <= scale + 1e-7).all()
    assert (noisy[:, :3].abs().max(0).values > 0.9 * scale[:3]).all()  # fills its range
    assert (noisy[:, -29:] == 0).all()
