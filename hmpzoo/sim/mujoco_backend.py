"""C MuJoCo backend: N `MjData`, stepped by a pool of threads (`mj_step` releases the GIL).

Layout. Envs are split into contiguous chunks, one a thread (the calling thread
takes the last chunk, a pool of threads - 1 workers the others). A worker steps its
envs and copies each env's state into preallocated float32 numpy arrays; the
public tensors are `torch.from_numpy` views of those arrays, so reading them costs
nothing and they stay the same objects for the life of the sim. Each env is
computed from its own `MjData` alone, so results are bitwise identical whatever
the thread count.

Per-env parameters. C MuJoCo keeps friction and COM (`geom_friction`, `body_ipos`)
in the `MjModel`. All envs share one model until an env's parameters are set;
from then on that env steps its own copy of the model (copy on write). A G1
model is small, so a copy an env is the simplest correct design for the CPU
batch sizes this backend serves (tens to hundreds of envs).

Timing of the views after `step`: qpos/qvel and the body tensors describe the
state reached after the last substep (kinematics are recomputed for it);
contacts and sensordata come from the last substep's forward pass, i.e. one
physics step (5 ms) earlier, as MuJoCo's `mj_step` leaves them. After `reset`
everything is computed at the new state.
"""

from __future__ import annotations

import copy
import os
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.sim.base import Sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.sim.kinematics import MAX_STATE_VALUE, body_lin_vel_w, contact_pair_codes, geom_kinds

_W = mujoco.mjtWarning
_BAD = [int(_W.mjWARN_BADQPOS), int(_W.mjWARN_BADQVEL), int(_W.mjWARN_BADQACC)]
_FULL = [int(_W.mjWARN_CONTACTFULL), int(_W.mjWARN_CNSTRFULL)]


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def chunk_bounds(n: int, parts: int) -> list[tuple[int, int]]:
    """Split range(n) into `parts` contiguous, nearly equal [lo, hi) chunks."""
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def self_contact_force(d: mujoco.MjData, j: int) -> float:
    """Normal force (N) of contact j: its one row (condim 1) or the sum of its pyramid's rows."""
    c = d.contact[j]
    if c.efc_address < 0:
        return 0.0
    rows = 1 if c.dim == 1 else 2 * (c.dim - 1)
    return float(d.efc_force[c.efc_address : c.efc_address + rows].sum())


class MujocoSim(Sim):
    """N G1 worlds on C MuJoCo (float64 inside, float32 torch views on the CPU)."""

    def __init__(self, robot: Robot, spec: SimSpec):
        if spec.device != "cpu":
            raise ValueError(f"the mujoco backend runs on the CPU, not {spec.device!r}")
        self.robot, self.spec = robot, spec
        self.num_envs = n = spec.num_envs
        self.device = torch.device("cpu")
        self._model = copy.copy(robot.model)  # shared by envs with default parameters; never mutated
        m = self._model
        self._models: list[mujoco.MjModel] = [m] * n
        self._datas = [mujoco.MjData(m) for _ in range(n)]
        self.threads = min(spec.threads or available_cores(), n)
        self._chunks = chunk_bounds(n, self.threads)
        self._pool = ThreadPoolExecutor(self.threads - 1, "hmpzoo-mj") if self.threads > 1 else None

        nb = m.nbody
        f32 = np.float32
        self._qpos = np.zeros((n, m.nq), f32)
        self._qvel = np.zeros((n, m.nv), f32)
        self._xpos = np.zeros((n, nb, 3), f32)
        self._xquat = np.zeros((n, nb, 4), f32)
        self._cvel = np.zeros((n, nb, 6), f32)
        self._subtree_com = np.zeros((n, nb, 3), f32)
        self._sensordata = np.zeros((n, m.nsensordata), f32)
        self._foot = np.zeros((n, 2), bool)
        self._self = np.zeros(n, bool)
        self._nan = np.zeros(n, bool)
        self._overflow = np.zeros(n, bool)
        self._ctrl = np.zeros((n, m.nu))  # float64, written by step() before the workers run
        self._bad = np.zeros(n, bool)  # MuJoCo reset the world inside the last step (BADQPOS/QVEL/QACC)
        self._warn = [d.warning.number for d in self._datas]  # live views of each MjData's warning counts
        self._pair_code = contact_pair_codes(geom_kinds(robot))
        self._nominal_qpos = robot.nominal_qpos.copy()
        self._root = m.body_rootid[1:].copy()

        view = torch.from_numpy
        self.qpos, self.qvel = view(self._qpos), view(self._qvel)
        self.body_pos_w = view(self._xpos)[:, 1:]
        self.body_quat_w = view(self._xquat)[:, 1:]
        self.body_ang_vel_w = view(self._cvel)[:, 1:, :3]
        self._lin_vel = np.zeros((n, nb - 1, 3), f32)
        self.body_lin_vel_w = view(self._lin_vel)
        self.sensordata = view(self._sensordata)
        self.foot_contact, self.self_contact = view(self._foot), view(self._self)
        self.nan_reset, self.overflowed = view(self._nan), view(self._overflow)
        self.encoder_bias = torch.zeros(n, m.nu)
        self.foot_friction = torch.full((n,), float(m.geom_friction[robot.foot_geom_ids[0], 0]))
        self.com_offset = {}
        self.reset_nominal(torch.arange(n))

    # --- per-env work, run by the workers -----------------------------------------------

    def _step_chunk(self, lo: int, hi: int) -> None:
        substeps, models, datas, ctrl, warn = self.spec.substeps, self._models, self._datas, self._ctrl, self._warn
        for i in range(lo, hi):
            m, d = models[i], datas[i]
            d.ctrl[:] = ctrl[i]
            mujoco.mj_step(m, d, substeps)
            w = warn[i]
            if w.any():
                # MuJoCo met a bad state inside a substep and reset the world to qpos0 itself;
                # a state gone bad in the last integration is caught by _finish_step().
                self._bad[i] = w[_BAD].any()
                self._overflow[i] |= w[_FULL].any()
                w[:] = 0
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            self._copy_out(i)

    def _finish_step(self) -> None:
        """Reset worlds that went bad (NaN, Inf, |x| >= 1e10) to the nominal keyframe; flag them."""
        ok = (np.abs(self._qpos) < MAX_STATE_VALUE).all(1) & (np.abs(self._qvel) < MAX_STATE_VALUE).all(1)
        np.logical_or(self._bad, ~ok, out=self._nan)
        for i in np.flatnonzero(self._nan):
            self._reset_env(int(i), self._nominal_qpos, 0.0)
        self._bad[:] = False

    def _reset_env(self, i: int, qpos, qvel) -> None:
        m, d = self._models[i], self._datas[i]
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)
        self._warn[i][:] = 0
        self._overflow[i] = False
        self._copy_out(i)

    def _copy_out(self, i: int) -> None:
        d = self._datas[i]
        self._qpos[i] = d.qpos
        self._qvel[i] = d.qvel
        self._xpos[i] = d.xpos
        self._xquat[i] = d.xquat
        self._cvel[i] = d.cvel
        self._subtree_com[i] = d.subtree_com
        self._sensordata[i] = d.sensordata
        if d.ncon:
            g = d.contact.geom
            codes = self._pair_code[g[:, 0], g[:, 1]]
            c = np.bitwise_or.reduce(codes)
            self._foot[i, 0], self._foot[i, 1] = c & 1, c & 2
            self._self[i] = any(self_contact_force(d, j) > g1.SELF_CONTACT_FORCE_N for j in np.flatnonzero(codes & 4))
        else:
            self._foot[i] = False
            self._self[i] = False

    def _run(self, fn) -> None:
        if self._pool is None:
            fn(0, self.num_envs)
            return
        # the calling thread takes the last chunk itself instead of waiting idle
        futures = [self._pool.submit(fn, lo, hi) for lo, hi in self._chunks[:-1]]
        fn(*self._chunks[-1])
        for f in futures:
            f.result()

    def _derive(self) -> None:
        # numpy, not torch: torch's intra-op threads would fight the workers for the cores
        body_lin_vel_w(self._cvel[:, 1:], self._xpos[:, 1:], self._subtree_com[:, self._root], self._lin_vel)

    def _own_model(self, i: int) -> mujoco.MjModel:
        """Env i's private model copy, made on first use (copy on write)."""
        if self._models[i] is self._model:
            self._models[i] = copy.copy(self._model)
        return self._models[i]

    # --- the Sim interface ------------------------------------------------------------

    def reset(self, env_ids: Tensor, qpos: Tensor, qvel: Tensor) -> None:
        ids = _ids(env_ids, self.num_envs)
        qpos = _rows(qpos, len(ids), self._model.nq, "qpos")
        qvel = _rows(qvel, len(ids), self._model.nv, "qvel")
        for k, i in enumerate(ids):
            self._reset_env(int(i), qpos[k], qvel[k])
        self._derive()

    def step(self, targets: Tensor) -> None:
        if targets.shape != (self.num_envs, self._model.nu):
            raise ValueError(f"targets must be ({self.num_envs}, {self._model.nu}), got {tuple(targets.shape)}")
        np.subtract(targets.detach().cpu().numpy(), self.encoder_bias.numpy(), out=self._ctrl)
        self._run(self._step_chunk)
        self._finish_step()
        self._derive()

    def kick(self, env_ids: Tensor, dv: Tensor) -> None:
        """Add dv (n, 6) = [linear world (3), angular base frame (3)] to the base velocity, in place."""
        ids = _ids(env_ids, self.num_envs)
        dv = _rows(dv, len(ids), 6, "dv")
        for k, i in enumerate(ids):
            m, d = self._models[i], self._datas[i]
            d.qvel[:6] += dv[k]
            mujoco.mj_comVel(m, d)
            self._copy_out(int(i))
        self._derive()

    def set_foot_friction(self, env_ids: Tensor, friction: Tensor) -> None:
        ids = _ids(env_ids, self.num_envs)
        f = np.array(np.broadcast_to(np.asarray(torch.as_tensor(friction).cpu(), np.float64).reshape(-1), len(ids)))
        for k, i in enumerate(ids):
            self._own_model(int(i)).geom_friction[self.robot.foot_geom_ids, 0] = f[k]
        self.foot_friction[torch.as_tensor(ids)] = torch.as_tensor(f, dtype=torch.float32)

    def set_com_offset(self, env_ids: Tensor, body: str, offset: Tensor) -> None:
        ids = _ids(env_ids, self.num_envs)
        b = self.robot.body_ids([body])[0] + 1  # model index (world is 0)
        off = _rows(offset, len(ids), 3, "offset")
        for k, i in enumerate(ids):
            self._own_model(int(i)).body_ipos[b] = self._model.body_ipos[b] + off[k]
        rec = self.com_offset.setdefault(body, torch.zeros(self.num_envs, 3))
        rec[torch.as_tensor(ids)] = torch.as_tensor(off, dtype=torch.float32)

    def raw_physics_step(self, targets: Tensor, parallel: bool = True) -> None:
        """Benchmark hook: ctrl = targets - bias and `mj_step` x substeps for every env, nothing else.

        No NaN check, copies or derivations: the torch views go stale until the next
        `step`/`reset`. parallel=False steps every env on the calling thread.
        """
        np.subtract(targets.detach().cpu().numpy(), self.encoder_bias.numpy(), out=self._ctrl)
        if parallel:
            self._run(self._raw_chunk)
        else:
            self._raw_chunk(0, self.num_envs)

    def _raw_chunk(self, lo: int, hi: int) -> None:
        substeps, models, datas, ctrl = self.spec.substeps, self._models, self._datas, self._ctrl
        for i in range(lo, hi):
            d = datas[i]
            d.ctrl[:] = ctrl[i]
            mujoco.mj_step(models[i], d, substeps)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


def _ids(env_ids: Tensor, n: int) -> np.ndarray:
    ids = np.asarray(torch.as_tensor(env_ids).detach().cpu(), dtype=np.int64).reshape(-1)
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        raise IndexError(f"env ids must lie in [0, {n}), got {ids.min()}..{ids.max()}")
    return ids


def _rows(x, n: int, width: int, what: str) -> np.ndarray:
    a = np.asarray(torch.as_tensor(x).detach().cpu(), dtype=np.float64)
    if a.shape != (n, width):
        raise ValueError(f"{what} must be ({n}, {width}), got {tuple(a.shape)}")
    return a
