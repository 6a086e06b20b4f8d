"""Every protocol that can be sharded gives the same rows whether its envs run in one batch or in shards.

The shards run here one after another in one process, each with its global env offset (what a torchrun rank
uses), and `merge_shards` joins them as rank 0 does; `tests/integration/test_distributed.py` runs the real
thing with torchrun for velocity_tracking. Per-env random streams make each env's draws independent of the
batch, and on the mujoco backend each env's physics is its own; the policy is a random joint-space network,
so the envs fall at different steps and draw resets for themselves.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from hmpzoo import distributed
from hmpzoo.assets.config import RobotSpec
from hmpzoo.eval.policies import load_policy
from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.runner import ROLLOUTS, UNSHARDABLE, merge_shards
from hmpzoo.models.config import JointPolicySpec
from hmpzoo.models.joint_policy import JointPolicy
from hmpzoo.sim import make_sim
from hmpzoo.sim.config import SimSpec

ENVS, SHARDS = 4, 2
SIZE = {"velocity_tracking": 3.0, "recovery": 8.0, "speed_progression": None, "navigation": 4.0,
        "tracking_fidelity": 3.0}  # fmt: skip
OVERRIDES = {"tracking_fidelity": ["tracking_fidelity.motion_set=motions/synthetic_tiny.yaml"]}
COMMAND_DIM = {"tracking_fidelity": 64}  # the motion command m_t; the others: a velocity command


@pytest.fixture(scope="module")
def policies(tmp_path_factory) -> dict[int, Path]:
    """Random joint-space networks by command size: 3 (velocity commands) and 64 (tracking's motion command)."""
    folders = {}
    for command_dim in (3, 64):
        torch.manual_seed(1)
        p = JointPolicy(JointPolicySpec(hidden_dims=(32, 16), critic_dims=(16,)).expert_spec(), obs_dim=93,
                        command_dim=command_dim, action_dim=29)  # fmt: skip
        p.contract = {"training": {"task": "random init, untrained"}}
        folders[command_dim] = tmp_path_factory.mktemp("policy")
        p.save_pretrained(folders[command_dim])
    return folders


def _tables(robot, name: str, policy_dir: Path, num_envs: int, offset: int, monkeypatch) -> dict:
    over = [f"num_envs={num_envs}", "bootstrap.n_resamples=200", *OVERRIDES.get(name, [])]
    if SIZE[name] is not None:
        over.append(f"duration_s={SIZE[name]}")
    protocol = load_protocol(name, over)
    monkeypatch.setattr(distributed, "env_offset", lambda n: offset)  # this shard's first global env
    sim = make_sim(RobotSpec(), SimSpec(num_envs=num_envs, threads=1), robot)
    try:
        return ROLLOUTS[protocol.task](load_policy(str(policy_dir)), sim, protocol)
    finally:
        sim.close()


@pytest.mark.parametrize("name", sorted(SIZE))
def test_shards_merge_into_the_one_batch_rows(name: str, robot, policies: dict[int, Path], monkeypatch) -> None:
    assert name not in UNSHARDABLE
    policy = policies[COMMAND_DIM.get(name, 3)]
    one = merge_shards([_tables(robot, name, policy, ENVS, 0, monkeypatch)], ENVS)
    local = ENVS // SHARDS
    shards = [_tables(robot, name, policy, local, r * local, monkeypatch) for r in range(SHARDS)]
    merged = merge_shards(shards, local)
    assert merged.keys() == one.keys()
    for table in one:
        assert merged[table].rows == one[table].rows, table
    if name == "tracking_fidelity":  # the rows name clips (str columns), and the untrained policy fails some
        assert any(r["terminated_clip"] for r in one["episodes"].rows)
