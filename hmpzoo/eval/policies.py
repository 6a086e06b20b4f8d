"""Policies an evaluation can run: built-in baselines that need no training, and checkpoints.

A policy maps the env's observation groups to actions of the env's action interface.
Built-ins act in joint space (target = q_nom + scale * a):

- `builtin:zero_action`: a = 0, a PD hold of the nominal ("knees bent") pose, i.e. standing
  still at the nominal pose.
- `builtin:hold_current`: targets follow the measured joint positions, so the PD loop only
  damps (the "let go" floor).

Neither balances the G1 for long (a PD hold topples in about 1 s): they show what the
tables look like and give every protocol a floor.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import torch
from tensordict import TensorDict
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.cli.errors import UserError
from hmpzoo.models.expert import ExpertPolicy
from hmpzoo.zoo.checkpoint import read_config
from hmpzoo.zoo.refs import checkpoint_hashes, resolve


class Policy(Protocol):
    name: str
    checkpoints: dict[str, str]  # file -> sha256 of every weight file it read

    def reset(self, env_ids: Tensor) -> None: ...

    def act(self, obs: TensorDict) -> Tensor:
        """obs groups (N, ·) -> actions (N, A)."""


class ZeroAction:
    """a = 0: joint targets at the nominal pose."""

    name = "builtin:zero_action"
    checkpoints: dict[str, str] = {}

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        return torch.zeros(obs.batch_size[0], g1.NUM_JOINTS, device=obs.device)


class HoldCurrent:
    """Joint targets at the measured joint positions of this step: the PD loop only damps."""

    name = "builtin:hold_current"
    checkpoints: dict[str, str] = {}

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        q_offset = obs["proprio"][:, 6 : 6 + g1.NUM_JOINTS]  # q - q_nom, entries 6:35 of p_t
        return q_offset / torch.tensor(g1.ACTION_SCALE, device=q_offset.device)


BUILTIN: dict[str, type] = {"zero_action": ZeroAction, "hold_current": HoldCurrent}


class ExpertCheckpoint:
    """A deployed motion-imitation expert (`model_type: expert`): reads proprio, history and command."""

    def __init__(self, ref: str, folder: Path, device: torch.device | str) -> None:
        self.name = ref
        self.model = ExpertPolicy.from_pretrained(folder, device)
        self.checkpoints = {"policy/model.safetensors": checkpoint_hashes(folder)["model.safetensors"]}
        training = self.model.contract.get("training", {})
        self.dataset = f"{training.get('motions', 'unknown motion set')} (trained on)"

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        return self.model(obs["proprio"], obs["history"], obs["command"])


CHECKPOINT_POLICIES: dict[str, type] = {"expert": ExpertCheckpoint}


def load_policy(ref: str, device: torch.device | str = "cpu") -> Policy:
    """A policy from a reference: `builtin:NAME`, a zoo id, `hf://org/repo@<commit>/dir` or a local folder."""
    kind, _, name = ref.partition(":")
    if kind == "builtin":
        if name not in BUILTIN:
            raise UserError(f"unknown built-in policy {name!r} (known: {', '.join(BUILTIN)})")
        return BUILTIN[name]()
    folder = resolve(ref)
    model_type = read_config(folder).get("model_type")
    if model_type not in CHECKPOINT_POLICIES:
        raise UserError(
            f"{ref}: a {model_type!r} checkpoint is not a policy (policies: {', '.join(CHECKPOINT_POLICIES)})"
        )
    return CHECKPOINT_POLICIES[model_type](ref, folder, device)
