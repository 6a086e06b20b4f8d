"""C MuJoCo backend: the G1 build, standing and toppling, views, NaN handling, determinism."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.eval.metrics import is_fallen, tilt_rad
from hmpzoo.sim.config import SimSpec
from hmpzoo.sim.kinematics import (
    CONTACT_LEFT_FOOT,
    CONTACT_RIGHT_FOOT,
    CONTACT_SELF,
    GEOM_LEFT_FOOT,
    GEOM_RIGHT_FOOT,
    GEOM_ROBOT,
    GEOM_STATIC,
    classify_contacts,
    contact_pair_codes,
    geom_kinds,
)
from hmpzoo.sim.mujoco_backend import MujocoSim, chunk_bounds


def _sim(robot: Robot, n: int, threads: int = 1) -> MujocoSim:
    return MujocoSim(robot, SimSpec(num_envs=n, threads=threads))


def _hold(robot: Robot, n: int) -> torch.Tensor:
    return torch.as_tensor(robot.nominal_qpos[7:], dtype=torch.float32).expand(n, -1).clone()


def test_g1_has_29_actuators_and_views_have_documented_shapes(robot):
    assert robot.model.nu == g1.NUM_JOINTS == 29
    sim = _sim(robot, 3)
    shapes = {
        "qpos": (3, 36),
        "qvel": (3, 35),
        "body_pos_w": (3, 30, 3),
        "body_quat_w": (3, 30, 4),
        "body_lin_vel_w": (3, 30, 3),
        "body_ang_vel_w": (3, 30, 3),
        "foot_contact": (3, 2),
        "self_contact": (3,),
        "sensordata": (3, robot.model.nsensordata),
        "nan_reset": (3,),
        "overflowed": (3,),
        "joint_pos": (3, 29),
        "joint_vel": (3, 29),
    }
    for name, shape in shapes.items():
        assert tuple(getattr(sim, name).shape) == shape, name
    assert sim.qpos.dtype == torch.float32
    torch.testing.assert_close(sim.qpos[0], torch.as_tensor(robot.nominal_qpos, dtype=torch.float32))


def test_views_are_stable_zero_copy_tensors(robot):
    sim = _sim(robot, 2)
    ptr, tensor = sim.qpos.data_ptr(), sim.qpos
    sim.step(_hold(robot, 2))
    assert sim.qpos is tensor and sim.qpos.data_ptr() == ptr
    assert np.shares_memory(sim.qpos.numpy(), sim._qpos)
    np.testing.assert_allclose(sim.qpos[1].numpy(), sim._datas[1].qpos, rtol=1e-6, atol=1e-7)


def test_pd_hold_stands_for_half_a_second_then_topples(robot):
    """From the nominal keyframe under PD hold: feet down and pelvis high for 0.5 s, fallen within 3 s."""
    sim = _sim(robot, 1)
    torso = robot.body_ids([g1.ANCHOR_BODY])[0]
    pelvis = robot.body_ids([g1.ROOT_BODY])[0]
    target = _hold(robot, 1)
    fell_at = None
    for k in range(1, 151):  # 150 control steps = 3 s
        sim.step(target)
        t = k * sim.spec.control_dt
        if t <= 0.5 + 1e-9:
            assert sim.body_pos_w[0, pelvis, 2] > 0.7, t
            if k >= 2:  # the feet start 3.5 mm above the floor and land within the first 40 ms
                assert sim.foot_contact[0].all(), t
            assert not is_fallen(tilt_rad(quat_w=sim.body_quat_w[:, torso]))[0]
        elif fell_at is None and is_fallen(tilt_rad(quat_w=sim.body_quat_w[:, torso]))[0]:
            fell_at = t
    assert fell_at is not None and 0.8 < fell_at < 3.0, fell_at
    assert sim.body_pos_w[0, pelvis, 2] < 0.4


def test_body_lin_vel_is_velocity_of_the_body_frame_origin(robot):
    sim = _sim(robot, 1)
    qvel = torch.zeros(1, 35)
    qvel[0, :6] = torch.tensor([0.3, -0.2, 0.1, 0.5, -0.4, 0.7])
    qvel[0, 6:] = torch.linspace(-1, 1, 29)
    qpos = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32).unsqueeze(0).clone()
    qpos[0, 2] = 1.5
    sim.reset(torch.tensor([0]), qpos, qvel)
    m, d = sim._models[0], sim._datas[0]
    res = np.zeros(6)
    for b in range(1, m.nbody):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)  # [ang, lin] world, at xpos
        np.testing.assert_allclose(sim.body_lin_vel_w[0, b - 1].numpy(), res[3:], atol=1e-5)
        np.testing.assert_allclose(sim.body_ang_vel_w[0, b - 1].numpy(), res[:3], atol=1e-5)


def test_reset_and_kick(robot):
    sim = _sim(robot, 3)
    qpos = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32).expand(2, -1).clone()
    qpos[:, 0] = torch.tensor([1.0, -2.0])
    qvel = torch.zeros(2, 35)
    qvel[:, 6] = 0.5
    sim.reset(torch.tensor([0, 2]), qpos, qvel)
    torch.testing.assert_close(sim.qpos[[0, 2]], qpos)
    torch.testing.assert_close(sim.qvel[[0, 2]], qvel)
    assert sim.qpos[1, 0] == 0.0
    pelvis = robot.body_ids([g1.ROOT_BODY])[0]
    before = sim.body_lin_vel_w[:, pelvis].clone()
    dv = torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    sim.kick(torch.tensor([1]), dv)
    torch.testing.assert_close(sim.qvel[1, :6], dv[0])
    torch.testing.assert_close(sim.body_lin_vel_w[1, pelvis], before[1] + dv[0, :3])
    torch.testing.assert_close(sim.body_lin_vel_w[[0, 2], pelvis], before[[0, 2]])


def test_encoder_bias_shifts_the_pd_setpoint(robot):
    """ctrl = targets - bias: the applied target sits `bias` below the commanded one."""
    sim = _sim(robot, 1)
    bias = torch.full((1, 29), 0.01)
    sim.set_encoder_bias(torch.tensor([0]), bias)
    sim.step(_hold(robot, 1))
    np.testing.assert_allclose(sim._datas[0].ctrl, (_hold(robot, 1) - bias)[0].numpy(), rtol=1e-6)
    torch.testing.assert_close(sim.joint_pos, sim.qpos[:, 7:] + bias)


def test_per_env_parameters_copy_the_model_only_for_that_env(robot):
    sim = _sim(robot, 3)
    base_friction = robot.model.geom_friction.copy()
    sim.set_foot_friction(torch.tensor([1]), torch.tensor([1.1]))
    sim.set_com_offset(torch.tensor([2]), g1.ANCHOR_BODY, torch.tensor([[0.02, -0.05, 0.05]]))
    assert sim._models[0] is sim._model and sim._models[1] is not sim._model
    assert sim._models[2] is not sim._models[1]
    np.testing.assert_array_equal(robot.model.geom_friction, base_friction)  # the shared robot is untouched
    np.testing.assert_allclose(sim._models[1].geom_friction[robot.foot_geom_ids, 0], 1.1)
    torso = robot.body_ids([g1.ANCHOR_BODY])[0] + 1
    np.testing.assert_allclose(sim._models[2].body_ipos[torso] - robot.model.body_ipos[torso], [0.02, -0.05, 0.05])
    torch.testing.assert_close(sim.foot_friction, torch.tensor([g1.FOOT_FRICTION, 1.1, g1.FOOT_FRICTION]))
    torch.testing.assert_close(sim.com_offset[g1.ANCHOR_BODY][2], torch.tensor([0.02, -0.05, 0.05]))
    for _ in range(15):
        sim.step(_hold(robot, 3))
    assert not torch.equal(sim.qpos[0], sim.qpos[2])  # the COM shift changes that world's motion


@pytest.mark.parametrize("where", ["qvel", "qacc_warmstart"])
def test_nan_world_is_reset_and_flagged_without_touching_the_others(robot, where, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    clean, sim = _sim(robot, 3), _sim(robot, 3, threads=2)
    target = _hold(robot, 3)
    for s in (clean, sim):
        for _ in range(3):
            s.step(target)
    getattr(sim._datas[1], where)[4] = np.nan
    sim.step(target)
    clean.step(target)
    assert sim.nan_reset.tolist() == [False, True, False]
    assert torch.isfinite(sim.qpos).all() and torch.isfinite(sim.qvel).all()
    torch.testing.assert_close(sim.qpos[1], torch.as_tensor(robot.nominal_qpos, dtype=torch.float32))
    assert torch.equal(sim.qpos[[0, 2]], clean.qpos[[0, 2]])  # bitwise: the batch never noticed
    sim.step(target)
    assert not sim.nan_reset.any()


def test_state_gone_bad_in_the_last_integration_is_caught(robot):
    sim = _sim(robot, 2)
    sim._datas[0].qvel[6] = 1e12  # huge but finite: MuJoCo's own check only sees it at the next substep
    sim._qvel[0, 6] = 1e12
    sim._finish_step()
    assert sim.nan_reset.tolist() == [True, False]
    assert sim.qvel[0].abs().max() == 0


def test_thread_count_does_not_change_a_single_bit(robot):
    n, steps = 7, 20
    gen = torch.Generator().manual_seed(3)
    targets = _hold(robot, n) + 0.2 * torch.randn(steps, n, 29, generator=gen)
    friction = 0.3 + 0.9 * torch.rand(n, generator=gen)
    offset = 0.05 * torch.rand(n, 3, generator=gen)
    runs = []
    for threads in (1, 2, 3):
        sim = _sim(robot, n, threads)
        assert sim.threads == threads
        ids = torch.arange(n)
        sim.set_foot_friction(ids, friction)
        sim.set_com_offset(ids, g1.ANCHOR_BODY, offset)
        for k in range(steps):
            sim.step(targets[k])
            if k == 10:
                sim.kick(ids[::2], torch.full((4, 6), 0.3))
        views = ("qpos", "qvel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "sensordata", "foot_contact")
        runs.append({v: getattr(sim, v).clone() for v in views})
        sim.close()
    for other in runs[1:]:
        for v, x in runs[0].items():
            assert torch.equal(x, other[v]), v


def test_chunks_are_contiguous_and_cover_every_env():
    assert chunk_bounds(64, 2) == [(0, 32), (32, 64)]
    assert chunk_bounds(5, 3) == [(0, 2), (2, 3), (3, 5)]
    assert chunk_bounds(2, 4) == [(0, 1), (1, 2)]


def test_contact_classification_on_hand_made_pairs(robot):
    k1 = np.array([GEOM_LEFT_FOOT, GEOM_STATIC, GEOM_ROBOT, GEOM_RIGHT_FOOT, GEOM_ROBOT])
    k2 = np.array([GEOM_STATIC, GEOM_RIGHT_FOOT, GEOM_STATIC, GEOM_LEFT_FOOT, GEOM_ROBOT])
    left, right, own = classify_contacts(k1, k2)
    assert left.tolist() == [True, False, False, False, False]
    assert right.tolist() == [False, True, False, False, False]
    assert own.tolist() == [False, False, False, True, True]
    kinds = geom_kinds(robot)
    assert (kinds == GEOM_LEFT_FOOT).sum() == 7 and (kinds == GEOM_RIGHT_FOOT).sum() == 7
    floor = mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    codes = contact_pair_codes(kinds)
    lf, rf = robot.foot_geom_ids[0], robot.foot_geom_ids[-1]
    assert codes[lf, floor] == codes[floor, lf] == CONTACT_LEFT_FOOT
    assert codes[floor, rf] == CONTACT_RIGHT_FOOT
    assert codes[lf, rf] == CONTACT_SELF


def test_standing_robot_has_no_self_contact(robot):
    sim = _sim(robot, 1)
    for _ in range(10):
        sim.step(_hold(robot, 1))
    assert sim.foot_contact.all() and not sim.self_contact.any()


def test_make_sim_mujoco_never_imports_warp():
    code = (
        "import sys; from hmpzoo.sim import make_sim; from hmpzoo.assets.config import RobotSpec; "
        "from hmpzoo.sim.config import SimSpec; s = make_sim(RobotSpec(), SimSpec(num_envs=1)); "
        "assert type(s).__name__ == 'MujocoSim'; assert 'warp' not in sys.modules, 'warp imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bad_inputs_raise_clear_errors(robot):
    sim = _sim(robot, 2)
    with pytest.raises(ValueError, match=r"targets must be \(2, 29\)"):
        sim.step(torch.zeros(2, 28))
    with pytest.raises(IndexError, match="env ids"):
        sim.reset_nominal(torch.tensor([5]))
    with pytest.raises(KeyError, match="no bodies"):
        sim.set_com_offset(torch.tensor([0]), "tail_link", torch.zeros(1, 3))
