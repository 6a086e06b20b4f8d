"""hmpzoo.utils.quat (w x y z) against MuJoCo's own quaternion routines and closed forms."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from hmpzoo.utils import quat as Q


def T(x) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.float64)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def random_quats(rng: np.random.Generator, n: int) -> torch.Tensor:
    q = rng.normal(size=(n, 4))
    return torch.from_numpy(q / np.linalg.norm(q, axis=1, keepdims=True))


def test_multiply_rotate_match_mujoco(rng: np.random.Generator) -> None:
    a, b = random_quats(rng, 50), random_quats(rng, 50)
    v = torch.from_numpy(rng.normal(size=(50, 3)))
    ab = Q.multiply(a, b)
    for i in range(50):
        want = np.zeros(4)
        mujoco.mju_mulQuat(want, a[i].numpy(), b[i].numpy())
        np.testing.assert_allclose(ab[i].numpy(), want, atol=1e-12)
        rv = np.zeros(3)
        mujoco.mju_rotVecQuat(rv, v[i].numpy(), a[i].numpy())
        np.testing.assert_allclose(Q.rotate(a[i], v[i]).numpy(), rv, atol=1e-12)
    # inverse rotation undoes rotation; conjugate and inverse agree on unit quaternions
    torch.testing.assert_close(Q.rotate_inverse(a, Q.rotate(a, v)), v)
    torch.testing.assert_close(Q.inverse(a), Q.conjugate(a))
    torch.testing.assert_close(Q.standardize(Q.multiply(a, Q.inverse(a))), T([1.0, 0, 0, 0]).expand(50, 4))


def test_axis_angle_round_trip_and_mujoco(rng: np.random.Generator) -> None:
    rv = torch.from_numpy(rng.normal(size=(100, 3)))
    rv = rv / rv.norm(dim=-1, keepdim=True) * torch.from_numpy(rng.uniform(0, math.pi - 1e-3, (100, 1)))
    q = Q.from_axis_angle(rv)
    torch.testing.assert_close(Q.to_axis_angle(q), rv)
    for i in range(5):
        want = np.zeros(4)
        angle = float(rv[i].norm())
        mujoco.mju_axisAngle2Quat(want, (rv[i] / angle).numpy(), angle)
        np.testing.assert_allclose(q[i].numpy(), want, atol=1e-12)
    tiny = T([[1e-9, -2e-9, 3e-9], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(Q.to_axis_angle(Q.from_axis_angle(tiny)), tiny)
    # the short way round: q and -q give the same rotation vector
    torch.testing.assert_close(Q.to_axis_angle(-q), rv)


def test_rpy_round_trip_and_yaw(rng: np.random.Generator) -> None:
    roll = torch.from_numpy(rng.uniform(-3.0, 3.0, 200))
    pitch = torch.from_numpy(rng.uniform(-1.5, 1.5, 200))
    yaw = torch.from_numpy(rng.uniform(-3.1, 3.1, 200))
    q = Q.from_rpy(roll, pitch, yaw)
    r, p, y = Q.to_rpy(q)
    torch.testing.assert_close((r, p, y), (roll, pitch, yaw))
    torch.testing.assert_close(Q.yaw(q), yaw)
    # q = qz(yaw) qy(pitch) qx(roll)
    ax = lambda axis, ang: Q.from_axis_angle(torch.stack([ang * (axis == k) for k in range(3)], -1))  # noqa: E731
    torch.testing.assert_close(q, Q.multiply(ax(2, yaw), Q.multiply(ax(1, pitch), ax(0, roll))))
    # the heading quaternion keeps only yaw
    hy = Q.yaw_quat(q)
    torch.testing.assert_close(Q.to_rpy(hy)[2], yaw)
    torch.testing.assert_close(hy[:, 1:3], torch.zeros(200, 2, dtype=torch.float64))


def test_slerp_constant_rate_and_endpoints(rng: np.random.Generator) -> None:
    axis = T([0.3, -0.5, 0.8])
    axis = axis / axis.norm()
    q0, q1 = Q.from_axis_angle(0.2 * axis), Q.from_axis_angle(1.4 * axis)
    t = torch.linspace(0, 1, 11, dtype=torch.float64)
    got = Q.slerp(q0.expand(11, 4), q1.expand(11, 4), t)
    want = Q.from_axis_angle((0.2 + 1.2 * t)[:, None] * axis)
    torch.testing.assert_close(got, want)
    # shorter arc: slerp towards -q1 is the same path
    torch.testing.assert_close(Q.standardize(Q.slerp(q0.expand(11, 4), -q1.expand(11, 4), t)), Q.standardize(want))
    # nearly equal quaternions do not divide by zero
    q = random_quats(rng, 4)
    torch.testing.assert_close(Q.slerp(q, q, 0.5), q)


def test_projected_gravity_and_angle() -> None:
    upright = T([1.0, 0, 0, 0])
    torch.testing.assert_close(Q.projected_gravity(upright), T([0.0, 0, -1]))
    pitched = Q.from_rpy(T(0.0), T(math.pi / 2), T(0.3))
    # nose down by 90 degrees: gravity points along the body's +x
    torch.testing.assert_close(Q.projected_gravity(pitched), T([1.0, 0, 0]), atol=1e-9, rtol=0)
    a = Q.from_axis_angle(T([0.0, 0.0, 0.5]))
    b = Q.from_axis_angle(T([0.0, 0.0, -0.25]))
    torch.testing.assert_close(Q.angle_between(a, b), T(0.75))
    torch.testing.assert_close(Q.angle_between(a, -a), T(0.0), atol=2e-7, rtol=0)
