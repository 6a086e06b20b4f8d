"""mujoco-warp backend on warp's CPU device: parity with C MuJoCo, NaN handling, overflow, views.

The first warp step of a fresh machine JIT-compiles kernels (about 15-25 s on
CPU, cached in ~/.cache/warp afterwards); every test here shares one compile.

Parity tolerances. Both backends run the same model, C MuJoCo in float64 and
mujoco-warp in float32. Without contacts (robot in the air) the dynamics are
smooth and 50 control steps agree to about 3e-7 rad. Standing, the first 0.7 s
agree to about 5e-6 rad; after that the PD hold starts to topple and contact
points on the foot capsules switch on and off, which amplifies float32
round-off (measured: 1e-4 rad at 0.8 s, 4e-2 rad at 1.0 s). So the standing test
stops at 30 control steps (0.6 s), with per-env friction, COM offset, encoder
bias and a kick in the middle, and the 50-step test runs in the air.
"""

from __future__ import annotations

import pytest
import torch

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.sim.base import SimOverflowError
from hmpzoo.sim.config import SimSpec
from hmpzoo.sim.mujoco_backend import MujocoSim

pytestmark = pytest.mark.warp
wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from hmpzoo.sim.warp_backend import WarpSim  # noqa: E402

N = 3


@pytest.fixture(scope="module")
def pair(robot):
    """(C MuJoCo sim, warp CPU sim) with N worlds each."""
    cpu = MujocoSim(robot, SimSpec(num_envs=N, threads=1))
    warp = WarpSim(robot, SimSpec(backend="warp", device="cpu", num_envs=N))
    return cpu, warp


def _nominal(robot: Robot) -> torch.Tensor:
    return torch.as_tensor(robot.nominal_qpos, dtype=torch.float32)


def test_views_are_warp_arrays_without_copies(pair):
    _, sim = pair
    assert sim.qpos.data_ptr() == sim._d.qpos.ptr
    assert sim.body_pos_w.data_ptr() == sim._d.xpos.ptr + 3 * 4  # world body skipped, float32
    assert sim._friction.shape == (N, sim._m.geom_friction.shape[1], 3)  # one friction table a world
    assert sim.qpos.dtype == torch.float32 and sim.device == torch.device("cpu")


def test_parity_in_the_air_for_50_control_steps(robot, pair):
    cpu, warp = pair
    ids = torch.arange(N)
    qpos = _nominal(robot).expand(N, -1).clone()
    qpos[:, 2] = 6.0  # falls 4.9 m in 1 s: no contact
    for s in (cpu, warp):
        s.set_encoder_bias(ids, torch.zeros(N, 29))
        s.reset(ids, qpos, torch.zeros(N, 35))
    phase = torch.arange(29) * 0.7 + torch.arange(N).unsqueeze(1)
    for k in range(50):
        targets = _nominal(robot)[7:] + 0.3 * torch.sin(phase + 0.2 * k)
        cpu.step(targets)
        warp.step(targets)
    assert not cpu.foot_contact.any() and not warp.foot_contact.any()
    torch.testing.assert_close(warp.qpos[:, 7:], cpu.qpos[:, 7:], atol=1e-5, rtol=0)
    torch.testing.assert_close(warp.qvel, cpu.qvel, atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(warp.body_pos_w, cpu.body_pos_w, atol=1e-5, rtol=0)
    torch.testing.assert_close(warp.body_lin_vel_w, cpu.body_lin_vel_w, atol=1e-4, rtol=1e-4)


def test_parity_standing_with_randomized_parameters_and_a_kick(robot, pair):
    cpu, warp = pair
    ids = torch.arange(N)
    friction = torch.tensor([0.3, 0.8, 1.2])
    offset = torch.tensor([[0.025, 0.05, -0.05], [-0.025, -0.05, 0.05], [0.0, 0.03, 0.0]])
    bias = 0.01 * torch.randn(N, 29, generator=torch.Generator().manual_seed(0))
    dv = torch.tensor([[0.5, 0, 0, 0, 0, 0.5], [0, -0.5, 0, 0.2, 0, 0], [0, 0, 0, 0, 0, 0]])
    for s in (cpu, warp):
        s.reset_nominal(ids)
        s.set_foot_friction(ids, friction)
        s.set_com_offset(ids, g1.ANCHOR_BODY, offset)
        s.set_encoder_bias(ids, bias)
    targets = _nominal(robot)[7:].expand(N, -1)
    for k in range(30):
        for s in (cpu, warp):
            s.step(targets)
            if k == 14:
                s.kick(ids, dv)
        assert torch.equal(warp.foot_contact, cpu.foot_contact), k
    assert cpu.foot_contact.all()
    torch.testing.assert_close(warp.qpos[:, 7:], cpu.qpos[:, 7:], atol=1e-4, rtol=0)
    torch.testing.assert_close(warp.body_pos_w, cpu.body_pos_w, atol=1e-4, rtol=0)
    torch.testing.assert_close(warp.foot_friction, cpu.foot_friction)
    torch.testing.assert_close(warp.com_offset[g1.ANCHOR_BODY], cpu.com_offset[g1.ANCHOR_BODY])
    for s in (cpu, warp):
        s.set_foot_friction(ids, torch.full((N,), g1.FOOT_FRICTION))
        s.set_com_offset(ids, g1.ANCHOR_BODY, torch.zeros(N, 3))
        s.set_encoder_bias(ids, torch.zeros(N, 29))


@pytest.mark.parametrize("where", ["qvel", "qacc_warmstart"])
def test_nan_world_is_reset_and_flagged(robot, pair, where):
    _, sim = pair
    ids = torch.arange(N)
    sim.reset_nominal(ids)
    targets = _nominal(robot)[7:].expand(N, -1)
    for _ in range(3):  # feet down: the solver has constraints, so it reads the warm start
        sim.step(targets)
    if where == "qvel":
        sim.qvel[2, 3] = float("nan")
    else:  # one NaN entry is harmless (the solver falls back to qacc_smooth); a NaN row is not
        sim._qacc_warmstart[2] = float("nan")
    sim.step(targets)
    assert sim.nan_reset.tolist() == [False, False, True]
    assert torch.isfinite(sim.qpos).all() and torch.isfinite(sim.qvel).all()
    assert torch.isfinite(sim.body_lin_vel_w).all() and torch.isfinite(sim.sensordata).all()
    torch.testing.assert_close(sim.qpos[2], _nominal(robot))
    assert sim.qpos[0, 2] < 0.76  # world 0 kept stepping
    sim.step(targets)
    assert not sim.nan_reset.any()


def test_overflow_raises_a_clear_error_or_flags(robot):
    spec = SimSpec(backend="warp", device="cpu", num_envs=2, njmax=8)
    sim = WarpSim(robot, spec)
    targets = _nominal(robot)[7:].expand(2, -1)
    sim.step(targets)  # feet still above the floor
    with pytest.raises(SimOverflowError, match=r"NEFC.*sim\.njmax \(now 8"):
        for _ in range(3):
            sim.step(targets)
    flagging = WarpSim(robot, spec, on_overflow="flag")
    for _ in range(4):
        flagging.step(targets)
    assert flagging.overflowed.all()
    flagging.reset_nominal(torch.tensor([0]))
    assert flagging.overflowed.tolist() == [False, True]
