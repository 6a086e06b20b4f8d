"""The motion library: m_t on a hand-made clip, reference states, RSI, weights, adaptive sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.envs.random import EnvRandom
from hmpzoo.motion.clip import Clip, MotionError, kinematics_hash
from hmpzoo.motion.command import COMMAND_DIM, COMMAND_SLICES
from hmpzoo.motion.config import AdaptiveSamplingSpec, MotionSamplingSpec, ResetNoiseSpec, SyntheticSource
from hmpzoo.motion.convert import to_clip
from hmpzoo.motion.library import MotionLibrary
from hmpzoo.motion.synthetic import synthetic_set
from hmpzoo.utils import quat as Q


def hand_clip(robot: Robot, name: str, frames: int, *, yaw0: float, yaw_rate: float) -> Clip:
    """Root at height 0.7 moving at (1.0, 0.5, 0) m/s world, roll 0.1, pitch -0.2, yaw yaw0 + yaw_rate t;
    joint k at 0.01 k + 0.02 k t. Bodies other than the root are copies of it (unused by m_t)."""
    t = np.arange(frames) / 50.0
    nb = len(robot.body_names)
    yaw = torch.from_numpy(yaw0 + yaw_rate * t)
    quat = Q.from_rpy(torch.full_like(yaw, 0.1), torch.full_like(yaw, -0.2), yaw).numpy()
    pos = np.stack([1.0 * t, 0.5 * t, np.full_like(t, 0.7)], -1)
    k = np.arange(g1.NUM_JOINTS)
    rep = lambda x: np.repeat(x[:, None], nb, axis=1)  # noqa: E731
    return Clip(
        name=name, fps=50.0, joint_pos=0.01 * k + 0.02 * k * t[:, None],
        joint_vel=np.tile(0.02 * k, (frames, 1)), body_pos_w=rep(pos), body_quat_w=rep(quat),
        body_lin_vel_w=rep(np.tile([1.0, 0.5, 0.0], (frames, 1))),
        body_ang_vel_w=rep(np.tile([0.0, 0.0, yaw_rate], (frames, 1))),
        body_names=robot.body_names, joint_names=g1.JOINT_NAMES, robot_hash=kinematics_hash(robot.model),
    )  # fmt: skip


def test_command_on_a_hand_made_clip(robot: Robot) -> None:
    clips = [
        hand_clip(robot, "a", 100, yaw0=math.pi / 2, yaw_rate=0.0),
        hand_clip(robot, "b", 60, yaw0=0.0, yaw_rate=0.5),
    ]
    lib = MotionLibrary(clips, robot)
    ids, frames = torch.tensor([0, 0, 1, 1]), torch.tensor([0, 49, 0, 500])  # 500: past the end -> last frame
    m = lib.command(ids, frames)
    assert m.shape == (4, COMMAND_DIM) == (4, 64)
    k = torch.arange(29, dtype=torch.float32)
    t = torch.tensor([0.0, 49 / 50, 0.0, 59 / 50])
    torch.testing.assert_close(m[:, COMMAND_SLICES["joint_pos"]], 0.01 * k + 0.02 * k * t[:, None])
    torch.testing.assert_close(m[:, COMMAND_SLICES["joint_vel"]], (0.02 * k).expand(4, 29))
    # heading frame of clip a: x along world +y, so world (1, 0.5) is (0.5, -1)
    v = m[:, COMMAND_SLICES["base_lin_vel_xy_h"]]
    torch.testing.assert_close(v[:2], torch.tensor([[0.5, -1.0], [0.5, -1.0]]))
    yaw_b = 0.5 * t[2:]
    want_b = torch.stack([torch.cos(yaw_b) + 0.5 * torch.sin(yaw_b), -torch.sin(yaw_b) + 0.5 * torch.cos(yaw_b)], -1)
    torch.testing.assert_close(v[2:], want_b)
    torch.testing.assert_close(m[:, COMMAND_SLICES["yaw_rate"]].squeeze(-1), torch.tensor([0.0, 0.0, 0.5, 0.5]))
    torch.testing.assert_close(m[:, COMMAND_SLICES["base_height"]].squeeze(-1), torch.full((4,), 0.7))
    torch.testing.assert_close(m[:, COMMAND_SLICES["base_roll"]].squeeze(-1), torch.full((4,), 0.1))
    torch.testing.assert_close(m[:, COMMAND_SLICES["base_pitch"]].squeeze(-1), torch.full((4,), -0.2))


def test_state_qpos_qvel_layout(robot: Robot) -> None:
    lib = MotionLibrary([hand_clip(robot, "b", 60, yaw0=0.3, yaw_rate=0.5)], robot)
    s = lib.state(torch.tensor([0, 0]), torch.tensor([10, 20]))
    assert s.qpos.shape == (2, 36) and s.qvel.shape == (2, 35) and s.body_pos_w.shape == (2, 30, 3)
    torch.testing.assert_close(s.qpos[:, 3:7], s.body_quat_w[:, 0])
    torch.testing.assert_close(s.qpos[:, torch.as_tensor(robot.joint_qpos_adr)], s.joint_pos)
    torch.testing.assert_close(s.qvel[:, 0:3], s.body_lin_vel_w[:, 0])  # world frame
    # MuJoCo's free joint wants the angular velocity in the base frame
    torch.testing.assert_close(s.qvel[:, 3:6], Q.rotate_inverse(s.body_quat_w[:, 0], s.body_ang_vel_w[:, 0]))
    assert not torch.allclose(s.qvel[:, 3:6], s.body_ang_vel_w[:, 0])
    assert lib.at_end(torch.tensor([0, 0]), torch.tensor([58, 59])).tolist() == [False, True]


def test_refuses_a_clip_for_another_robot(robot: Robot) -> None:
    from dataclasses import replace

    clip = hand_clip(robot, "a", 10, yaw0=0.0, yaw_rate=0.0)
    with pytest.raises(MotionError, match="converted for robot model"):
        MotionLibrary([replace(clip, robot_hash="0" * 16)], robot)


@pytest.fixture(scope="module")
def synthetic_clips(robot: Robot) -> list[Clip]:
    spec = SyntheticSource(type="synthetic", num_clips=2, duration_s=4.0, seed=3)
    return [to_clip(t, robot, synthetic=True) for t in synthetic_set(robot, spec)]


def test_rsi_without_and_with_noise(robot: Robot, synthetic_clips: list[Clip]) -> None:
    lib = MotionLibrary(synthetic_clips, robot)
    ids, frames = lib.sample(EnvRandom(0, 2000).all())
    ref = lib.state(ids, frames)
    qpos, qvel = lib.rsi(ids, frames, noise=ResetNoiseSpec(enabled=False))
    torch.testing.assert_close(qpos, ref.qpos)
    torch.testing.assert_close(qvel, ref.qvel)
    noise = ResetNoiseSpec()
    qpos, qvel = lib.rsi(ids, frames, draws=EnvRandom(1, 2000).all())
    dp = qpos[:, :3] - ref.qpos[:, :3]
    assert (dp[:, 0].abs() <= 0.05 + 1e-6).all() and (dp[:, 2].abs() <= 0.01 + 1e-6).all()
    assert dp[:, 0].abs().max() > 0.04  # the noise is there
    ang = Q.angle_between(qpos[:, 3:7], ref.qpos[:, 3:7])
    assert ang.max() <= math.sqrt(0.1**2 + 0.1**2 + 0.2**2) + 1e-5 and ang.mean() > 0.05
    dv = qvel[:, :3] - ref.qvel[:, :3]
    assert (dv[:, :2].abs() <= 0.5 + 1e-6).all() and dv[:, 0].abs().max() > 0.4
    dw = Q.rotate(qpos[:, 3:7], qvel[:, 3:6]) - ref.body_ang_vel_w[:, 0]  # back to world frame
    assert (dw[:, 2].abs() <= noise.ang_vel_z[1] + 1e-5).all() and dw[:, 2].abs().max() > 0.6
    lim = torch.as_tensor(robot.soft_joint_limits, dtype=torch.float32)
    jp = qpos[:, torch.as_tensor(robot.joint_qpos_adr)]
    assert ((jp >= lim[:, 0] - 1e-6) & (jp <= lim[:, 1] + 1e-6)).all()
    assert (jp - ref.joint_pos).abs().max() > 0.09


def test_sampling_follows_clip_weights(robot: Robot, synthetic_clips: list[Clip]) -> None:
    short = synthetic_clips[0]
    long = to_clip(synthetic_set(robot, SyntheticSource(type="synthetic", num_clips=1, duration_s=12.0))[0], robot)
    g = EnvRandom(0, 40000).all()
    by_clip = MotionLibrary([short, long], robot, weights=[1.0, 3.0], sample_by="clip")
    ids, frames = by_clip.sample(g)
    assert abs((ids == 1).float().mean().item() - 0.75) < 0.01
    assert (frames >= 0).all() and (frames < by_clip.num_frames[ids]).all()
    by_time = MotionLibrary([short, long], robot)  # uniform in time: 201 vs 601 frames
    ids, _ = by_time.sample(g)
    assert abs((ids == 1).float().mean().item() - 601 / 802) < 0.01


def test_adaptive_sampling_by_failure_rates(robot: Robot, synthetic_clips: list[Clip]) -> None:
    spec = MotionSamplingSpec(adaptive=AdaptiveSamplingSpec(alpha=0.001, uniform_ratio=0.1, kernel_size=1))
    lib = MotionLibrary(synthetic_clips, robot, sampling=spec)
    s = lib.sampler
    assert s.num_bins == 10  # 201 frames a clip: four 1-s bins and a 1-frame bin each
    base = lib.bin_probabilities().clone()
    torch.testing.assert_close(base, s.base)  # nothing failed yet: the base
    b = int(s.bin_of(torch.tensor([1]), torch.tensor([130])))  # bin 2 of clip 1
    c = int(s.bin_of(torch.tensor([0]), torch.tensor([10])))  # bin 0 of clip 0
    assert (b, c) == (7, 0)

    def run(lib: MotionLibrary, envs_in_b: int, fails_in_b: int, steps: int = 300) -> torch.Tensor:
        """envs_in_b envs sit in bin b and 10 in bin c each step; fails_in_b fail in b, 1 in c."""
        for _ in range(steps):
            clip = torch.tensor([1] * envs_in_b + [0] * 10)
            frame = torch.tensor([130] * envs_in_b + [10] * 10)
            lib.observe(clip, frame)
            failed = torch.zeros(len(clip), dtype=torch.bool)
            failed[:fails_in_b], failed[envs_in_b] = True, True
            lib.update_failures(clip, frame, failed)
        return lib.bin_probabilities()

    p = run(lib, envs_in_b=10, fails_in_b=2)
    rates = torch.zeros(10)
    rates[b], rates[c] = 0.2, 0.1  # failures per env-step: 2 of 10 in b, 1 of 10 in c
    torch.testing.assert_close(s.rates(), rates)
    score = rates.clone()
    score[b - 1] += 0.8 * rates[b]  # the kernel: lambda x the next bin's rate, same clip only
    w = base * score
    torch.testing.assert_close(p, 0.9 * w / w.sum() + 0.1 * base)
    assert p[b] > 3 * base[b] and p[c] > base[c] and p[9] < base[9]
    # a rate does not grow with how often its bin is drawn: ten times the envs and failures in b, same p
    lib = MotionLibrary(synthetic_clips, robot, sampling=spec)
    s = lib.sampler
    torch.testing.assert_close(run(lib, envs_in_b=100, fails_in_b=20), p)
    # the log's view: clip 1 holds the failing bin, so it gets more than its base share (0.5) of the starts
    stats = s.log_stats()
    torch.testing.assert_close(s.clip_probabilities().sum(), torch.tensor(1.0))
    assert stats["sampling_top_clip_share"] == pytest.approx(float(p[5:].sum()), rel=1e-5)
    assert stats["sampling_top_clip_base_share"] == pytest.approx(0.5) and stats["sampling_top_clip_share"] > 0.5
    assert 0.0 < stats["sampling_entropy"] < 1.0
    ids, frames = lib.sample(EnvRandom(0, 50000).all())
    hit = (s.bin_of(ids, frames) == b).float().mean().item()
    assert abs(hit - p[b].item()) < 0.01
    off = MotionLibrary(
        synthetic_clips, robot, sampling=MotionSamplingSpec(adaptive=AdaptiveSamplingSpec(enabled=False))
    )
    off.update_failures(torch.tensor([1]), torch.tensor([130]), torch.tensor([True]))
    torch.testing.assert_close(off.bin_probabilities(), off.sampler.base)
    assert off.sampler.log_stats()["sampling_top_clip_share"] == pytest.approx(0.5)
