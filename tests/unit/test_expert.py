"""The expert actor (rsl-rl model) and its exported inference policy give the same actions."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from hmpzoo.models.config import ExpertSpec
from hmpzoo.models.expert import ExpertActor, ExpertPolicy, deployment_contract
from hmpzoo.zoo.checkpoint import CheckpointError


def _obs(n: int = 6, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {"proprio": torch.randn(n, 93, generator=g) * 2 + 1, "history": torch.randn(n, 10, 93, generator=g),
         "command": torch.randn(n, 64, generator=g) * 3},
        batch_size=[n],
    )  # fmt: skip


def _actor() -> ExpertActor:
    torch.manual_seed(0)
    groups = {"actor": ["proprio", "history", "command"]}
    dist = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
    actor = ExpertActor(_obs(), groups, "actor", 29, spec={}, distribution_cfg=dist)
    for s in range(3):
        actor.update_normalization(_obs(64, s + 1))
    return actor


def test_export_round_trip_reproduces_the_actor(tmp_path: Path) -> None:
    actor = _actor()
    obs = _obs(seed=9)
    expected = actor(obs)  # deterministic output: the Gaussian mean
    policy = ExpertPolicy.from_actor(actor, ExpertSpec(), deployment_contract("abc", 0.02))
    policy.save_pretrained(tmp_path)
    loaded = ExpertPolicy.from_pretrained(tmp_path)
    got = loaded(obs["proprio"], obs["history"], obs["command"])
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
    assert loaded.contract["joint_names"][0] == "left_hip_pitch_joint" and loaded.contract["control_dt"] == 0.02


def test_actor_refuses_other_groups() -> None:
    with pytest.raises(ValueError, match="reads groups"):
        ExpertActor(_obs(), {"actor": ["proprio", "command"]}, "actor", 29)


def test_wrong_model_type_refused(tmp_path: Path) -> None:
    policy = ExpertPolicy(ExpertSpec())
    policy.save_pretrained(tmp_path)
    cfg = (tmp_path / "config.json").read_text().replace('"model_type": "expert"', '"model_type": "hmp"')
    (tmp_path / "config.json").write_text(cfg)
    with pytest.raises(CheckpointError, match="not an hmpzoo expert"):
        ExpertPolicy.from_pretrained(tmp_path)
