"""Point-goal navigation: goal frames, progress, ring sampling, scripted sequences, the task on hand-set states."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.sim import make_sim
from hmpzoo.sim.base import Sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.tasks.config import GoalRingSpec, NavigationTaskSpec
from hmpzoo.tasks.navigation import (
    NavigationTask,
    ScriptedGoals,
    approach_speed,
    goal_command,
    goal_in_heading_frame,
    sample_ring,
    start_frame_to_world,
)
from hmpzoo.utils.quat import from_rpy


@pytest.fixture(scope="module")
def sim() -> Iterator[Sim]:
    s = make_sim(RobotSpec(), SimSpec(num_envs=3, threads=1))
    yield s
    s.close()


def test_goal_in_heading_frame_ignores_tilt() -> None:
    pos = torch.tensor([[1.0, 2.0, 0.7], [1.0, 2.0, 0.7]])
    quat = from_rpy(torch.tensor([0.0, 0.4]), torch.tensor([0.0, -0.5]), torch.tensor([math.pi / 2, math.pi / 2]))
    goal = torch.tensor([[1.0, 3.0], [0.0, 2.0]])  # 1 m ahead (facing +y); 1 m to the right... of the second
    b = goal_in_heading_frame(goal, pos, quat)
    assert b[0].tolist() == pytest.approx([1.0, 0.0], abs=1e-6)
    assert b[1].tolist() == pytest.approx([0.0, 1.0], abs=1e-6)  # -x world is the robot's left when facing +y
    assert goal_command(torch.tensor([[3.0, -4.0]])).tolist() == [[3.0, -4.0, 5.0]]


def test_approach_speed_sign_and_clip() -> None:
    prev, now = torch.tensor([2.0, 2.0, 2.0]), torch.tensor([1.99, 2.01, 1.5])
    v = approach_speed(prev, now, dt=0.02, clip_mps=4.0)
    assert v.tolist() == pytest.approx([0.5, -0.5, 4.0], abs=1e-5)


def test_ring_samples_cover_the_ring_uniformly_by_area() -> None:
    x = sample_ring(torch.rand(20000, 2, generator=torch.Generator().manual_seed(0)), 1.0, 5.0)
    r = x.norm(dim=-1)
    assert r.min() >= 1.0 - 1e-5 and r.max() <= 5.0 + 1e-5
    assert (r**2).mean().item() == pytest.approx(13.0, rel=0.02)  # E[r^2] = (1 + 25) / 2 when uniform in area
    quadrants = torch.bincount((x[:, 0] > 0).long() * 2 + (x[:, 1] > 0).long(), minlength=4)
    assert (quadrants > 4500).all()
    with pytest.raises(ValueError, match="min_radius_m"):
        GoalRingSpec(min_radius_m=3.0, max_radius_m=2.0)


def test_start_frame_to_world() -> None:
    w = start_frame_to_world(torch.tensor([[2.0, 0.0], [0.0, 1.0]]), torch.tensor([[1.0, 1.0]] * 2),
                             torch.tensor([math.pi / 2] * 2))  # fmt: skip
    assert torch.allclose(w, torch.tensor([[1.0, 3.0], [0.0, 1.0]]), atol=1e-6)


def test_scripted_goals_walk_repeat_and_exhaust() -> None:
    seqs = [[(1.0, 0.0), (2.0, 0.0)], [(0.0, 1.0)]]
    goals = ScriptedGoals(seqs, torch.tensor([0, 1, 0]), repeat=True)
    goals.bind(3, torch.device("cpu"), torch.Generator())
    ids = torch.arange(3)
    first = goals.first(ids, torch.tensor([[0.0, 0.0], [5.0, 0.0], [0.0, 0.0]]), torch.tensor([0.0, 0.0, math.pi]))
    assert torch.allclose(first, torch.tensor([[1.0, 0.0], [5.0, 1.0], [-1.0, 0.0]]), atol=1e-6)
    nxt = goals.next(torch.tensor([0, 1]), torch.tensor([[1.0, 0.0], [5.0, 1.0]]), torch.tensor([0.0, 0.5]))
    # env 0: second point of its pass; env 1: its one-point sequence starts again from (5, 1), yaw 0.5
    assert nxt[0].tolist() == pytest.approx([2.0, 0.0], abs=1e-6)
    assert nxt[1].tolist() == pytest.approx([5.0 - math.sin(0.5), 1.0 + math.cos(0.5)], abs=1e-6)
    again = goals.next(torch.tensor([0]), torch.tensor([[2.0, 0.0]]), torch.tensor([math.pi / 2]))
    assert again[0].tolist() == pytest.approx([2.0, 1.0], abs=1e-6) and not goals.exhausted().any()

    once = ScriptedGoals(seqs, torch.tensor([1]), repeat=False)
    once.bind(1, torch.device("cpu"), torch.Generator())
    once.first(torch.tensor([0]), torch.zeros(1, 2), torch.zeros(1))
    last = once.next(torch.tensor([0]), torch.tensor([[0.0, 1.0]]), torch.zeros(1))
    assert torch.allclose(last, torch.tensor([[0.0, 1.0]])) and once.exhausted().tolist() == [True]
    with pytest.raises(ValueError, match="assignment"):
        ScriptedGoals(seqs, torch.tensor([2]), repeat=True)


def test_task_progress_arrival_and_new_goal(sim: Sim) -> None:
    spec = NavigationTaskSpec(goals=GoalRingSpec(min_radius_m=2.0, max_radius_m=3.0), goal_timeout_s=1.0)
    task = NavigationTask(spec)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False))  # binds the task
    ids = torch.arange(3)
    qpos, qvel = task.reset(ids)
    assert qpos.shape == (3, 36) and qvel.shape == (3, 35)
    sim.reset(ids, qpos, qvel)  # the start state, applied as the env does
    d0 = task.goal_w.norm(dim=-1)  # the robot starts at the origin
    assert ((d0 >= 2.0 - 1e-5) & (d0 <= 3.0 + 1e-5)).all()
    cmd = task.observations(torch.zeros(3, 93), torch.zeros(3, 93))["command"]
    assert cmd.shape == (3, 3) and cmd[:, 2].tolist() == pytest.approx(d0.tolist(), abs=1e-5)

    old_goal = task.goal_w.clone()
    q = sim.qpos.clone()
    q[0, :2] = old_goal[0] * 0.9  # env 0 within 0.5 m: reached
    q[1, :2] = old_goal[1] * (0.01 / d0[1])  # env 1 1 cm closer: progress 0.5 m/s
    q[2, :2] = -old_goal[2] * 0.001  # env 2 a little farther away
    sim.reset(ids, q, torch.zeros_like(sim.qvel))  # hand-set base positions, as if after a step
    task.advance()
    assert task.last_reached.tolist() == [True, False, False] and task.goals_reached.tolist() == [1, 0, 0]
    assert not torch.equal(task.goal_w[0], old_goal[0]) and torch.equal(task.goal_w[1:], old_goal[1:])
    assert (task.goal_w[0] - sim.qpos[0, :2]).norm() >= 2.0 - 1e-5  # the new goal is on the ring around the robot
    r = task.rewards()
    assert set(r) == {"progress", "reach", "flat_orientation", "action_rate", "fall"}
    assert r["progress"][1].item() == pytest.approx(0.5 * env.dt, rel=1e-3)
    assert r["progress"][2] < 0 and r["progress"][0] == pytest.approx(4.0 * env.dt)  # clipped
    assert r["reach"].tolist() == [1.0, 0.0, 0.0] and (r["fall"] == 0).all()

    for _ in range(round(1.0 / env.dt)):  # env 1 and 2 time out within the 1 s goal timeout
        task.advance()
    assert not torch.equal(task.goal_w[1:], old_goal[1:])

    q = sim.qpos[2:].clone()
    q[0, 3:7] = torch.tensor([math.cos(0.7), math.sin(0.7), 0.0, 0.0])  # base rolled 80 deg, the torso with it
    sim.reset(torch.tensor([2]), q, torch.zeros(1, sim.qvel.shape[1]))
    assert task.terminated().tolist() == [False, False, True]
    assert task.last_lin_vel_w.shape == (3, 3) and task.rewards()["fall"][2] == spec.rewards.fall


def test_curriculum_grows_the_goal_ring(sim: Sim) -> None:
    spec = NavigationTaskSpec(goals=GoalRingSpec(min_radius_m=1.0, initial_max_radius_m=1.5, max_radius_m=4.0),
                              curriculum_iterations=10)  # fmt: skip
    task = NavigationTask(spec)
    LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=2)  # binds the task
    ids = torch.arange(3)
    far = []
    for iteration in (0, 5, 10):
        task.set_curriculum(iteration)
        outer = 1.5 + task.level * 2.5
        d = torch.cat([task.goals.next(ids, torch.zeros(3, 3), torch.zeros(3)).norm(dim=-1) for _ in range(200)])
        assert (d >= 1.0 - 1e-5).all() and (d <= outer + 1e-5).all() and d.max() > outer - 0.1
        far.append(float(d.max()))
    assert far[0] < 1.5 + 1e-5 < far[1] < far[2]
    with pytest.raises(ValueError, match="initial_max_radius_m"):
        GoalRingSpec(min_radius_m=1.0, initial_max_radius_m=6.0, max_radius_m=5.0)
