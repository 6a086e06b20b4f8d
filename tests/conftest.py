"""Shared test settings: one torch thread (the 2-core CI machine also runs the physics threads)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """torch's intra-op threads compete with MuJoCo's worker threads for the cores: use one."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
