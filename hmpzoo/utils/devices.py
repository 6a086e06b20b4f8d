"""How logs, results and benchmarks name the device they ran on."""

from __future__ import annotations

import platform

import torch


def device_name(device: torch.device) -> str:
    """The GPU's name (`NVIDIA H100 80GB HBM3`) or `cpu (<processor>, <N> threads)`."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"
