"""Every metric on hand-made inputs whose answer is known."""

from __future__ import annotations

import math

import pytest
import torch

from hmpzoo.assets.g1 import FALL_TILT_RAD, TRACKED_BODIES
from hmpzoo.eval import metrics as M
from hmpzoo.utils import quat

BODIES = ["world_dummy", *TRACKED_BODIES, "left_toe_link"]  # 16 bodies, 14 of them tracked
B = len(BODIES)


def _rot(axis, angle):
    return quat.from_axis_angle(torch.tensor(axis, dtype=torch.float64) * angle)


def test_body_pos_error_known_offset_and_untracked_bodies_ignored():
    T, N = 5, 3
    ref = torch.randn(T, N, B, 3, dtype=torch.float64)
    pos = ref.clone()
    pos[..., 1:-1, 0] += 0.05  # 50 mm on every tracked body
    pos[..., 0, :] += 10.0  # untracked bodies may be anywhere
    pos[..., -1, :] += 10.0
    err = M.body_pos_error_mm(pos, ref, BODIES)
    assert err.shape == (N,)
    torch.testing.assert_close(err, torch.full((N,), 50.0, dtype=torch.float64))


def test_body_pos_error_mean_over_bodies_and_valid_steps():
    N = 2
    ref = torch.zeros(2, N, B, 3, dtype=torch.float64)
    pos = ref.clone()
    i = BODIES.index("pelvis")
    pos[0, :, i, 2] = 0.14  # one of 14 bodies off by 140 mm -> 10 mm mean at step 0
    pos[1, :, :, 2] = 5.0  # step 1 is garbage but invalid
    valid = torch.tensor([[True, True], [False, False]])
    torch.testing.assert_close(M.body_pos_error_mm(pos, ref, BODIES, valid=valid), torch.full((N,), 10.0).double())
    # single step (N, B, 3)
    torch.testing.assert_close(M.body_pos_error_mm(pos[0], ref[0], BODIES), torch.full((N,), 10.0).double())
    # a subset of tracked bodies
    sub = M.body_pos_error_mm(pos[0], ref[0], BODIES, bodies=["pelvis"])
    torch.testing.assert_close(sub, torch.full((N,), 140.0).double())


def test_rollout_without_valid_step_is_nan():
    ref = torch.zeros(3, 2, B, 3)
    pos = ref.clone()
    pos[..., 0] = 0.001
    valid = torch.tensor([[True, False]] * 3)
    err = M.body_pos_error_mm(pos, ref, BODIES, valid=valid)
    assert err[0].item() == pytest.approx(1.0, rel=1e-5) and math.isnan(err[1].item())


def test_untracked_or_missing_body_raises():
    x = torch.zeros(2, B, 3)
    with pytest.raises(M.MetricError, match="not tracked"):
        M.body_pos_error_mm(x, x, BODIES, bodies=["left_toe_link"])
    with pytest.raises(M.MetricError, match="not among"):
        M.body_pos_error_mm(x[:, 1:], x[:, 1:], BODIES[1:], tracked=[*TRACKED_BODIES, "head_link"])
    with pytest.raises(M.MetricError, match="bodies"):
        M.body_pos_error_mm(x, x, BODIES[:-1])
    with pytest.raises(M.MetricError, match="shapes differ"):
        M.body_pos_error_mm(x, x[:1], BODIES)


def test_body_orient_error_90_deg_is_half_pi():
    N = 4
    ref = quat.normalize(torch.randn(N, B, 4, dtype=torch.float64))
    q = quat.multiply(ref, _rot([0.0, 0.0, 1.0], math.pi / 2).expand(N, B, 4))
    torch.testing.assert_close(M.body_orient_error_rad(q, ref, BODIES), torch.full((N,), math.pi / 2).double())
    # q and -q are the same orientation
    torch.testing.assert_close(M.body_orient_error_rad(-ref, ref, BODIES), torch.zeros(N).double())


def test_quat_geodesic_accurate_near_zero():
    small = _rot([1.0, 0.0, 0.0], 1e-6).float()
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0])
    assert M.quat_geodesic_rad(small, ident).item() == pytest.approx(1e-6, rel=1e-3)


def test_joint_pos_error_is_l2_norm_over_joints():
    q = torch.zeros(3, 2, 29)
    ref = q.clone()
    ref[..., 0] = 0.3
    ref[..., 1] = 0.4
    torch.testing.assert_close(M.joint_pos_error_rad(q, ref), torch.full((2,), 0.5))
    ref = torch.full((2, 29), 0.1)  # 0.1 rad on every joint -> 0.1 sqrt(29), not 0.1
    torch.testing.assert_close(M.joint_pos_error_rad(torch.zeros(2, 29), ref), torch.full((2,), 0.1 * 29**0.5))


def test_action_norm_and_rate():
    a = torch.zeros(3, 1, 29)
    a[0, 0, :4] = 1.0  # norm 2
    a[1, 0, :4] = 2.0  # norm 4, change 2
    a[2, 0, :9] = 1.0  # norm 3, change |(-1,-1,-1,-1,1,1,1,1,1)| = 3
    torch.testing.assert_close(M.action_norm(a), torch.tensor([3.0]))
    torch.testing.assert_close(M.action_rate(a), torch.tensor([2.5]))
    # a pair counts only if both steps are valid
    valid = torch.tensor([[True], [True], [False]])
    torch.testing.assert_close(M.action_rate(a, valid), torch.tensor([2.0]))
    with pytest.raises(M.MetricError):
        M.action_rate(a[:1])


def test_velocity_rmse():
    T, N = 4, 2
    cmd = torch.zeros(T, N, 3)
    vel = torch.zeros(T, N, 3)
    vel[..., 0] = 0.3
    vel[..., 1] = 0.4  # planar error 0.5 every step
    vel[:2, 1, 0] = 3.3  # rollout 1 off by (3.3, 0.4) in its first two steps
    fallen = torch.zeros(T, N, dtype=torch.bool)
    valid = M.valid_until_fall(fallen)
    rm = M.lin_vel_rmse_mps(cmd, vel, valid)
    assert rm[0].item() == pytest.approx(0.5, abs=1e-6)
    assert rm[1].item() == pytest.approx(math.sqrt((2 * (3.3**2 + 0.16) + 2 * 0.25) / 4), abs=1e-5)
    wz_cmd = torch.ones(T, N)
    wz = torch.tensor([[1.0, 1.0], [3.0, 1.0], [1.0, 1.0], [-1.0, 1.0]])
    torch.testing.assert_close(M.ang_vel_rmse_radps(wz_cmd, wz), torch.tensor([math.sqrt(2.0), 0.0]))
    # after a fall nothing counts
    fallen[2, 0] = True
    v = M.valid_until_fall(fallen)
    assert v[:, 0].tolist() == [True, True, False, False] and v[:, 1].all()
    torch.testing.assert_close(M.ang_vel_rmse_radps(wz_cmd, wz, v), torch.tensor([math.sqrt(2.0), 0.0]))


def test_speed_along_heading():
    v = torch.tensor([[1.0, 1.0, 0.0]])
    assert M.speed_along_heading_mps(v, math.pi / 4).item() == pytest.approx(math.sqrt(2.0))
    assert M.speed_along_heading_mps(v, math.pi + math.pi / 4).item() == pytest.approx(-math.sqrt(2.0))


@pytest.mark.parametrize("deg, fallen", [(80.0, True), (60.0, False), (69.9, False), (70.1, True), (180.0, True)])
def test_fall_is_tilt_over_70_deg(deg, fallen):
    q = _rot([0.0, 1.0, 0.0], math.radians(deg))
    tilt_q = M.tilt_rad(quat_w=q)
    tilt_g = M.tilt_rad(projected_gravity_b=quat.projected_gravity(q))
    assert tilt_q.item() == pytest.approx(math.radians(deg), abs=1e-9)
    assert tilt_g.item() == pytest.approx(math.radians(deg), abs=1e-9)
    assert bool(M.is_fallen(tilt_q)) is fallen
    assert pytest.approx(math.radians(70.0)) == FALL_TILT_RAD


def test_tilt_ignores_heading():
    yaw = _rot([0.0, 0.0, 1.0], 2.0)
    roll = _rot([1.0, 0.0, 0.0], math.radians(80.0))
    assert M.tilt_rad(quat_w=quat.multiply(yaw, roll)).item() == pytest.approx(math.radians(80.0))


def test_fall_height_option_and_upright():
    tilt = torch.tensor([math.radians(10.0), math.radians(10.0), math.radians(45.0), math.radians(10.0)])
    h = torch.tensor([0.75, 0.2, 0.75, 0.45])
    assert M.is_fallen(tilt).tolist() == [False, False, False, False]
    assert M.is_fallen(tilt, h, min_base_height_m=0.3).tolist() == [False, True, False, False]
    assert M.is_upright(tilt, h).tolist() == [True, False, False, False]
    with pytest.raises(M.MetricError):
        M.is_fallen(tilt, None, min_base_height_m=0.3)


def test_first_fall_step_and_rate():
    fallen = torch.tensor([[0, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.bool)
    assert M.first_fall_step(fallen).tolist() == [2, 1, -1]
    assert M.fall_rate_pct(fallen.any(0)) == pytest.approx(200.0 / 3)


def test_fall_events_recovery_times_and_censoring():
    # dt 0.5 s, window 2 s, 12 steps (6 s)
    T, dt = 12, 0.5
    fallen = torch.zeros(T, 3, dtype=torch.bool)
    upright = torch.ones(T, 3, dtype=torch.bool)
    # env 0: falls at step 2, neither fallen nor upright at 4, upright at 5 -> 1.5 s; falls again at 8, up at 9
    fallen[2:4, 0] = True
    upright[2:5, 0] = False
    fallen[8, 0] = True
    upright[8, 0] = False
    # env 1: falls at step 1 and stays down until step 7 (3 s > window): not recovered in time
    fallen[1:7, 1] = True
    upright[1:7, 1] = False
    # env 2: falls at step 11, rollout ends: censored
    fallen[11, 2] = True
    upright[11, 2] = False
    ev = M.fall_events(fallen, upright, dt, window_s=2.0)
    assert ev.env.tolist() == [0, 0, 1, 2]
    assert ev.fall_step.tolist() == [2, 8, 1, 11]
    assert ev.upright_step.tolist() == [5, 9, 7, -1]
    t = ev.recovery_time_s.tolist()
    assert t[:3] == pytest.approx([1.5, 0.5, 3.0]) and math.isnan(t[3])
    assert ev.recovered.tolist() == [True, True, False, False]
    assert ev.censored.tolist() == [False, False, False, True]
    assert M.recovery_rate_pct(ev) == pytest.approx(200.0 / 3)
    assert M.recovery_time_s(ev).tolist() == pytest.approx([1.5, 0.5])


def test_navigation_metrics():
    base = torch.tensor([[0.0, 0.0, 0.7], [1.0, 1.0, 0.7]])
    goal = torch.tensor([[0.3, 0.4], [3.0, 1.0]])
    assert M.goal_reached(base, goal, 0.5).tolist() == [True, False]
    reached = torch.zeros(10, 2, dtype=torch.bool)
    reached[3, 0] = reached[7, 0] = True  # goals at t = 0.4 s and 0.8 s (dt 0.1): 0.4 s a goal
    spg = M.seconds_per_goal(reached, 0.1)
    assert spg[0].item() == pytest.approx(0.4) and math.isnan(spg[1].item())
    vel = torch.zeros(4, 1, 3)
    vel[..., 0] = 3.0
    vel[..., 1] = 4.0
    vel[3] = 100.0
    valid = torch.tensor([[True], [True], [True], [False]])
    assert M.mean_speed_mps(vel, valid).item() == pytest.approx(5.0)


def test_code_perplexity_and_usage():
    K = 16
    uniform = torch.arange(K).repeat(4).reshape(-1, 1)  # every code equally often
    single = torch.zeros(64, 1, dtype=torch.long)
    two = torch.tensor([0, 1] * 32).reshape(-1, 1)
    idx = torch.cat([uniform, single, two], dim=1)  # (64, 3): three stages
    torch.testing.assert_close(M.code_perplexity(idx, K), torch.tensor([16.0, 1.0, 2.0], dtype=torch.float64))
    torch.testing.assert_close(M.code_usage(idx, K), torch.tensor([1.0, 1 / 16, 2 / 16], dtype=torch.float64))
    with pytest.raises(M.MetricError):
        M.code_perplexity(idx + K, K)


def test_reference_in_robot_frame_removes_global_offset():
    N = 3
    ref_pos = torch.randn(N, B, 3, dtype=torch.float64)
    ref_quat = quat.normalize(torch.randn(N, B, 4, dtype=torch.float64))
    # the robot does the same pose, shifted 2 m in x, y and turned 40 deg in heading (same height)
    turn = _rot([0.0, 0.0, 1.0], math.radians(40.0)).expand(N, B, 4)
    shift = torch.tensor([2.0, -1.0, 0.0], dtype=torch.float64)
    rob_pos = quat.rotate(turn, ref_pos) + shift
    rob_quat = quat.multiply(turn, ref_quat)
    pos, q = M.reference_in_robot_frame(ref_pos, ref_quat, rob_pos, rob_quat, BODIES)
    assert M.body_pos_error_mm(rob_pos, pos, BODIES).abs().max().item() < 1e-6
    assert M.body_orient_error_rad(rob_quat, q, BODIES).abs().max().item() < 1e-6
    # in the world frame the same pose scores a large error
    assert M.body_pos_error_mm(rob_pos, ref_pos, BODIES).min().item() > 100.0
