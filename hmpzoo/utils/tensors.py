"""Small constants on the env's device, made once.

`torch.tensor(list, device="cuda")` copies from pageable host memory, which waits for the GPU's queue to
drain; inside the step loop that happens every step. `const` makes each constant once per device.
"""

from __future__ import annotations

import functools

import torch
from torch import Tensor


@functools.lru_cache(maxsize=256)
def const(values: tuple[float, ...], device: torch.device | str, dtype: torch.dtype = torch.float32) -> Tensor:
    """(len(values),) tensor on `device`; shared between callers: never write into it."""
    return torch.tensor(values, dtype=dtype, device=device)
