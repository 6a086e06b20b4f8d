"""Fall-recovery velocity tracking: fallen frames, kicks, upright reward, lying starts, the task on hand-set states."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from hmpzoo.assets import g1
from hmpzoo.assets.config import RobotSpec
from hmpzoo.assets.robot import Robot
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.envs.random import EnvRandom
from hmpzoo.eval.metrics import tilt_rad
from hmpzoo.motion.convert import RootTrajectory, to_clip
from hmpzoo.motion.library import MotionLibrary
from hmpzoo.sim import make_sim
from hmpzoo.sim.base import Sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.tasks.config import CommandRange, KickSpec, RecoveryTaskSpec
from hmpzoo.tasks.recovery import (
    FallenStarts,
    RecoveryTask,
    fallen_frame_mask,
    kick_velocity,
    lowest_collision_point_m,
    lying_qpos,
    upright_reward,
)
from hmpzoo.tasks.velocity import sample_commands
from hmpzoo.utils.quat import from_rpy, rotate


@pytest.fixture(scope="module")
def sim() -> Iterator[Sim]:
    s = make_sim(RobotSpec(), SimSpec(num_envs=4, threads=1))
    yield s
    s.close()


def _pitch(deg: list[float]) -> torch.Tensor:
    p = torch.tensor(deg) * math.pi / 180
    return from_rpy(torch.zeros_like(p), p, torch.zeros_like(p))


def test_fallen_frame_mask_by_tilt_or_height() -> None:
    quat = _pitch([0.0, 60.0, 80.0, 0.0, 180.0])
    height = torch.tensor([0.7, 0.5, 0.5, 0.2, 0.7])
    assert fallen_frame_mask(quat, height, math.radians(70), 0.35).tolist() == [False, False, True, True, True]


def test_kick_velocity_in_heading_frame() -> None:
    dv = kick_velocity(torch.tensor([0, 1, 0]), torch.tensor([5.0, 3.0, 5.0]), torch.tensor([1.0, 1.0, -1.0]),
                       torch.tensor([math.pi / 2, 0.0, 0.0]))  # fmt: skip
    assert dv.shape == (3, 6) and (dv[:, 2:] == 0).all()
    assert torch.allclose(dv[:, :2], torch.tensor([[0.0, 5.0], [0.0, 3.0], [-5.0, 0.0]]), atol=1e-6)


def test_upright_reward_values() -> None:
    r = upright_reward(torch.tensor([0.0, math.pi / 2, math.pi, 0.0]), torch.tensor([0.76, 0.38, 0.76, 1.0]), 0.76)
    assert r.tolist() == pytest.approx([1.0, 0.25, 0.0, 1.0], abs=1e-6)


def test_sample_commands_range_and_standing_share() -> None:
    r = CommandRange(vx=(-1.0, 3.0), vy=(-0.5, 0.5), wz=(1.0, 2.0))
    c = sample_commands(r, 0.25, EnvRandom(0, 10000).all())
    moving = c[(c != 0).any(-1)]
    assert (c == 0).all(-1).float().mean().item() == pytest.approx(0.25, abs=0.02)
    lo, hi = torch.tensor([-1.0, -0.5, 1.0]), torch.tensor([3.0, 0.5, 2.0])
    assert ((moving >= lo) & (moving <= hi)).all() and (moving.amax(0) > hi - 0.05).all()


def test_lying_pose_faces_and_clearance(robot: Robot) -> None:
    assert abs(lowest_collision_point_m(robot.model, robot.nominal_qpos)) < 0.01  # nominal: feet on the floor
    nominal = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32)
    q = lying_qpos(nominal, torch.tensor([1, -1]), torch.tensor([0.3, 0.3]), torch.zeros(2), torch.tensor([0.5, 0.5]))
    assert q[:, 2].tolist() == [0.5, 0.5] and torch.equal(q[:, 7:], nominal[7:].expand(2, -1))
    assert tilt_rad(quat_w=q[:, 3:7]).tolist() == pytest.approx([math.pi / 2] * 2, abs=1e-5)
    front = rotate(q[:, 3:7], torch.tensor([[1.0, 0.0, 0.0]] * 2))  # the pelvis x axis (the robot's front)
    assert front[:, 2].tolist() == pytest.approx([-1.0, 1.0], abs=1e-5)  # face down (on its front), face up

    spec = RecoveryTaskSpec(lying_clearance_m=0.03)
    starts = FallenStarts(spec, robot, None, "cpu")
    assert starts.source == "lying"
    qpos, qvel = starts.sample(EnvRandom(1, 64).all())
    assert qvel.abs().sum() == 0 and (tilt_rad(quat_w=qpos[:, 3:7]) > math.radians(80)).all()
    for i in range(4):  # roll noise moves the lowest point by a few cm at most
        assert lowest_collision_point_m(robot.model, qpos[i].double().numpy()) == pytest.approx(0.03, abs=0.05)
    for face in (1, -1):
        q0 = lying_qpos(nominal, torch.tensor([face]), torch.zeros(1), torch.zeros(1),
                        torch.tensor([starts.lying_height[face]]))[0]  # fmt: skip
        assert lowest_collision_point_m(robot.model, q0.double().numpy()) == pytest.approx(0.03, abs=1e-4)
    with pytest.raises(ValueError, match="lying_fallback is off"):
        FallenStarts(RecoveryTaskSpec(lying_fallback=False), robot, None, "cpu")


def _clip(robot: Robot, name: str, pitch_deg: np.ndarray, height: np.ndarray):
    t = len(pitch_deg)
    p = torch.from_numpy(np.radians(pitch_deg))
    quat = from_rpy(torch.zeros_like(p), p, torch.zeros_like(p)).numpy()
    pos = np.stack([np.linspace(2.0, 3.0, t), np.full(t, -1.0), height], -1)
    joints = np.tile(np.asarray(g1.NOMINAL_JOINT_POS), (t, 1))
    return to_clip(RootTrajectory(name=name, fps=50.0, root_pos=pos, root_quat=quat, joint_pos=joints), robot)


def test_reference_fallen_frames_come_from_fall_clips_only(robot: Robot) -> None:
    # waist joints at 0: torso and pelvis tilt alike. Fall clip: pitch 0 -> 90 deg over 31 frames, pelvis 0.76 -> 0.2
    pitch = np.linspace(0.0, 90.0, 31)
    height = np.linspace(0.76, 0.2, 31)
    fall = _clip(robot, "Recovery/fallAndGetUp_test", pitch, height)
    walk = _clip(robot, "WalkandRun/lying_but_not_a_fall_clip", np.full(20, 90.0), np.full(20, 0.2))
    lib = MotionLibrary([walk, fall], robot)
    starts = FallenStarts(RecoveryTaskSpec(), robot, lib, "cpu")
    assert starts.source == "reference"
    expect = [(1, f) for f in range(31) if pitch[f] > 70.0 + 1e-6 or height[f] < 0.35]
    assert [tuple(x) for x in starts.frames.tolist()] == expect
    qpos, qvel = starts.sample(EnvRandom(0, 16).all())
    assert (qpos[:, :2] == 0).all() and qpos.shape == (16, 36) and qvel.shape == (16, 35)
    assert ((tilt_rad(quat_w=qpos[:, 3:7]) > math.radians(55)) | (qpos[:, 2] < 0.45)).all()  # fallen, up to RSI noise

    none = FallenStarts(RecoveryTaskSpec(fall_clips="*nothing*"), robot, lib, "cpu")
    assert none.source == "lying"


def test_task_kicks_on_schedule_and_never_terminates(sim: Sim) -> None:
    spec = RecoveryTaskSpec(
        fallen_start_share=1.0, first_kick_s=(0.1, 0.1), kick_interval_s=(0.2, 0.2), kick_choice="alternate",
        kicks=[KickSpec(axis="sagittal", speed_mps=5.0), KickSpec(axis="lateral", speed_mps=3.0)],
        curriculum_iterations=0,  # the full task
    )  # fmt: skip
    task = RecoveryTask(spec)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False))  # binds the task
    ids = torch.arange(4)
    qpos, qvel = task.reset(ids)
    assert task.started_fallen.all() and (tilt_rad(quat_w=qpos[:, 3:7]) > math.radians(80)).all()
    sim.reset(ids, qpos, qvel)  # the start state, applied as the env does
    kicked_at, kicks = [], []
    for step in range(1, 31):  # no physics step in between: the base velocity changes by the kicks alone
        before = sim.qvel.clone()
        task.advance()
        change = sim.qvel - before
        if task.last_kicked.any():
            assert task.last_kicked.all()
            kicked_at.append(step)
            kicks.append(change)
        else:
            assert (change == 0).all()
    assert kicked_at == [5, 15, 25]  # 0.1 s, then every 0.2 s, at 50 Hz
    assert task.kick_count.tolist() == [3] * 4
    assert all((dv[:, 2:] == 0).all() for dv in kicks)  # horizontal base kicks: nothing else moves
    sizes = [dv[:, :2].norm(dim=-1) for dv in kicks]
    assert [s.tolist() for s in sizes] == [pytest.approx([5.0] * 4), pytest.approx([3.0] * 4),
                                           pytest.approx([5.0] * 4)]  # fmt: skip
    assert (task.command.abs() <= torch.tensor([3.0, 1.0, 3.0])).all()

    q = task.nominal.repeat(4, 1)  # hand-set poses, standing unless changed; the velocities of the kicks
    q[1, 3:7] = _pitch([80.0])[0]  # base pitched 80 deg, the torso with it
    q[2, 2] = 0.3  # low pelvis: not upright, not fallen
    sim.reset(ids, q, sim.qvel.clone())
    done = task.terminated()
    assert not done.any()
    assert task.last_fallen.tolist() == [False, True, False, False]
    assert task.last_upright.tolist() == [True, False, False, True]
    r = task.rewards()
    assert set(r) == {"track_lin_vel", "track_ang_vel", "upright", "standing", "action_rate"}
    assert r["standing"].tolist() == pytest.approx([0.5 * env.dt, 0.0, 0.0, 0.5 * env.dt])
    assert r["upright"][0] > r["upright"][2] > 0 and r["upright"][1] < r["upright"][0]


def test_curriculum_widens_commands_and_strengthens_kicks(sim: Sim) -> None:
    spec = RecoveryTaskSpec(fallen_start_share=0.0, first_kick_s=(0.02, 0.02), kick_interval_s=(1.0, 1.0),
                            kicks=[KickSpec(axis="sagittal", speed_mps=5.0)], curriculum_iterations=100,
                            initial_kick_scale=0.2)  # fmt: skip
    task = RecoveryTask(spec)
    LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False))  # binds the task
    ids = torch.arange(4)
    for iteration, scale in ((0, 0.2), (50, 0.6), (100, 1.0), (300, 1.0)):
        task.set_curriculum(iteration)
        qpos, qvel = task.reset(ids)
        sim.reset(ids, qpos, qvel)
        c = task.command
        if iteration == 0:  # forward walking only
            assert ((c[:, 0] >= 0) & (c[:, 0] <= 1)).all() and (c[:, 1:] == 0).all()
        before = sim.qvel.clone()
        task.advance()  # the first kick is due after one step
        assert task.last_kicked.all()
        torch.testing.assert_close((sim.qvel - before)[:, :2].norm(dim=-1), torch.full((4,), 5.0 * scale))
    assert task.command_range() == spec.commands
