"""The training state on disk: exact round trip, and states written before a part was saved."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from hmpzoo.cli.errors import UserError
from hmpzoo.train.state import load_training_state, save_training_state, saved_iteration


class _Counter:
    """A non-module part of the state (as the env is): one tensor."""

    def __init__(self) -> None:
        self.ema = torch.zeros(3)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"ema": self.ema}

    def load_state_dict(self, state: dict[str, torch.Tensor], strict: bool = True) -> None:
        self.ema.copy_(state["ema"])


def _model_and_opt(seed: int) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    torch.manual_seed(seed)
    model = torch.nn.Linear(4, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.randn(5, 4)).square().sum().backward()
    opt.step()
    return model, opt


def test_round_trip_is_exact(tmp_path: Path) -> None:
    model, opt = _model_and_opt(0)
    part = _Counter()
    part.ema += torch.tensor([0.1, 0.2, 0.3])
    save_training_state(tmp_path, {"actor": model, "env": part}, opt, {"iteration": 7})
    assert saved_iteration(tmp_path) == 7
    model2, opt2 = _model_and_opt(1)
    part2 = _Counter()
    meta = load_training_state(tmp_path, {"actor": model2, "env": part2}, opt2)
    assert meta["iteration"] == 7 and meta["not_restored"] == []
    assert all(
        torch.equal(a, b) for a, b in zip(model.state_dict().values(), model2.state_dict().values(), strict=True)
    )
    assert torch.equal(part2.ema, part.ema)
    assert torch.equal(opt2.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])


def test_a_part_missing_from_an_older_state(tmp_path: Path) -> None:
    """Optional parts the state lacks keep their fresh state and are reported; required ones are refused."""
    model, opt = _model_and_opt(0)
    save_training_state(tmp_path, {"actor": model}, opt, {"iteration": 3})
    part = _Counter()
    meta = load_training_state(tmp_path, {"actor": model, "env": part}, opt, optional=("env",))
    assert meta["not_restored"] == ["env"] and (part.ema == 0).all()
    with pytest.raises(KeyError, match=r"holds no 'env.\*' tensors"):
        load_training_state(tmp_path, {"actor": model, "env": part}, opt)
    assert saved_iteration(tmp_path / "nothing") == 0
    part.ema = torch.zeros(0)  # a part that keeps nothing is not reported
    part.state_dict = lambda: {}
    meta = load_training_state(tmp_path, {"actor": model, "env": part}, opt, optional=("env",))
    assert meta["not_restored"] == []


def test_a_part_that_does_not_fit_is_one_user_error(tmp_path: Path) -> None:
    """Another network size (torch's multi-line RuntimeError) is refused in one line that names the part."""
    model, opt = _model_and_opt(0)
    save_training_state(tmp_path, {"actor": model}, opt, {"iteration": 3})
    wider = torch.nn.Linear(4, 3)
    with pytest.raises(UserError) as e:
        load_training_state(tmp_path, {"actor": wider}, torch.optim.Adam(wider.parameters()))
    msg = str(e.value)
    assert "its 'actor' state does not fit this run" in msg and "\n" not in msg
