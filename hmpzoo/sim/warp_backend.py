"""mujoco-warp backend: all N worlds in one `mjw.Data`, on a CUDA device or on warp's CPU device.

Memory. Every public tensor is a `wp.to_torch` view of a warp array (no copies)
or a preallocated torch tensor written in place, so references stay valid for
the life of the sim. State is float32.

Step. `spec.substeps` calls of `mjw.step`, then kinematics, COM and COM
velocities at the new state (so body tensors match qpos/qvel, as on the C
backend). On CUDA with `spec.cuda_graph` the whole sequence is captured once as
a CUDA graph and replayed; on the CPU device it runs as plain launches. Torch and
warp work on different streams; every warp section waits on torch's current
stream and torch waits on warp's stream afterwards.

Per-env parameters. `put_model(..., batch_sizes={"geom_friction": N,
"body_ipos": N})` gives those model arrays a leading world dimension. They are
written in place through torch views, so the captured graph stays valid and is
never captured again.

Buffers. `nconmax` (`spec.nconmax`) is the contact budget a world, pooled over
all worlds (`naconmax = nconmax * N`): a world may use more if others use less.
`njmax` is a hard per-world limit on constraint rows. mujoco-warp does not grow
them: it raises bits in `Data.overflow` (nworld,) and the physics of those worlds
is wrong from then on. `overflowed` (N,) keeps those bits (buffer overflows only;
solver iteration limits are not errors) until the env's next reset, and `step`
raises `SimOverflowError` when `on_overflow="raise"` (the default).

Reset. Clears the warm start, applied forces and time of the chosen worlds, writes
qpos/qvel and runs `mjw.forward` on all worlds (forward does not change the
trajectory of the others: their state and warm start are left as they are).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.sim.base import Sim, SimOverflowError
from hmpzoo.sim.config import SimSpec
from hmpzoo.sim.kinematics import (
    CONTACT_LEFT_FOOT,
    CONTACT_RIGHT_FOOT,
    CONTACT_SELF,
    bad_worlds,
    body_lin_vel_w,
    contact_pair_codes,
    geom_kinds,
)


class WarpSim(Sim):
    """N G1 worlds on mujoco-warp (float32), torch views on `spec.device`."""

    def __init__(self, robot: Robot, spec: SimSpec, on_overflow: Literal["raise", "flag"] = "raise"):
        import warp as wp

        # No banner or per-module load lines (the first run compiles for a while: ~15 s CPU, ~90 s GPU).
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
        import mujoco_warp as mjw

        self._wp, self._mjw = wp, mjw
        self.robot, self.spec = robot, spec
        self.num_envs = n = spec.num_envs
        self.on_overflow = on_overflow
        wp.init()
        self._wp_device = dev = wp.get_device(spec.device)
        self.device = torch.device("cpu") if dev.is_cpu else torch.device(f"cuda:{dev.ordinal}")
        mjm = robot.model
        with wp.ScopedDevice(dev):
            self._m = mjw.put_model(mjm, batch_sizes={"geom_friction": n, "body_ipos": n})
            kinds = mjw.OverflowType
            # Report buffer overflows; reaching the solver's iteration limits is normal.
            self._overflow_mask = int(kinds.ALL) & ~int(kinds.ITERATIONS | kinds.LS_ITERATIONS)
            self._m.opt.warn_overflow = self._overflow_mask
            self._d = mjw.make_data(mjm, nworld=n, nconmax=spec.nconmax, njmax=spec.njmax)
            wp.synchronize_device(dev)  # model/data uploads done before torch reads them
        m, d, t = self._m, self._d, wp.to_torch

        self.qpos, self.qvel = t(d.qpos), t(d.qvel)
        self._ctrl = t(d.ctrl)
        xpos, xquat, self._cvel, self._subtree_com = t(d.xpos), t(d.xquat), t(d.cvel), t(d.subtree_com)
        self.body_pos_w, self.body_quat_w = xpos[:, 1:], xquat[:, 1:]
        self.body_ang_vel_w = self._cvel[:, 1:, :3]
        self.body_lin_vel_w = torch.zeros(n, mjm.nbody - 1, 3, device=self.device)
        self.sensordata = t(d.sensordata)
        self._qacc_warmstart, self._qfrc_applied = t(d.qacc_warmstart), t(d.qfrc_applied)
        self._xfrc_applied, self._time = t(d.xfrc_applied), t(d.time)
        self._contact_geom, self._contact_world, self._nacon = t(d.contact.geom), t(d.contact.worldid), t(d.nacon)
        self._contact_efc, self._efc_force = t(d.contact.efc_address), t(d.efc.force)
        self._overflow_bits = t(d.overflow)
        self._friction, self._ipos = t(m.geom_friction), t(m.body_ipos)
        self._ipos0 = self._ipos[0].clone()
        self._root = torch.as_tensor(mjm.body_rootid[1:], dtype=torch.long, device=self.device)
        self._feet = torch.as_tensor(robot.foot_geom_ids, dtype=torch.long, device=self.device)
        self._pair_code = torch.as_tensor(contact_pair_codes(geom_kinds(robot)), device=self.device)
        self._bits = torch.tensor([CONTACT_LEFT_FOOT, CONTACT_RIGHT_FOOT, CONTACT_SELF], device=self.device)
        self._contact_flags = torch.zeros(n, 3, dtype=torch.int32, device=self.device)
        self._slot = torch.arange(d.naconmax, device=self.device)

        self.foot_contact = torch.zeros(n, 2, dtype=torch.bool, device=self.device)
        self.self_contact = torch.zeros(n, dtype=torch.bool, device=self.device)
        self.nan_reset = torch.zeros(n, dtype=torch.bool, device=self.device)
        self.overflowed = torch.zeros(n, dtype=torch.bool, device=self.device)
        self.encoder_bias = torch.zeros(n, mjm.nu, device=self.device)
        self.foot_friction = self._friction[:, self._feet[0], 0].clone()
        self.com_offset = {}

        self._stream = wp.get_stream(dev) if dev.is_cuda else None
        self._graphs: dict[str, object] = {}
        self._torch_streams: dict[int, object] = {}
        if dev.is_cuda and spec.cuda_graph:
            self._capture()
            wp.synchronize_device(dev)
        self.reset_nominal(torch.arange(n, device=self.device))

    # --- warp sections ---------------------------------------------------------------

    def _physics(self) -> None:
        mjw, m, d = self._mjw, self._m, self._d
        for _ in range(self.spec.substeps):
            mjw.step(m, d)
        mjw.kinematics(m, d)
        mjw.com_pos(m, d)
        mjw.com_vel(m, d)

    def _forward(self) -> None:
        self._mjw.forward(self._m, self._d)

    def _com_vel(self) -> None:
        self._mjw.com_vel(self._m, self._d)

    def _capture(self) -> None:
        """Compile (first launches) and capture the three warp sections as CUDA graphs."""
        wp = self._wp
        with wp.ScopedDevice(self._wp_device):
            for name, fn in (("physics", self._physics), ("forward", self._forward), ("com_vel", self._com_vel)):
                fn()  # loads the kernels: nothing may compile during capture
                with wp.ScopedCapture(stream=self._stream) as cap:
                    fn()
                self._graphs[name] = cap.graph

    def _launch(self, name: str, fn) -> None:
        wp = self._wp
        if self._stream is None:
            with wp.ScopedDevice(self._wp_device):
                fn()
            return
        current = torch.cuda.current_stream(self.device)
        torch_stream = self._torch_streams.get(current.cuda_stream)
        if torch_stream is None:  # wrap each torch stream once
            torch_stream = self._torch_streams[current.cuda_stream] = wp.stream_from_torch(current)
        self._stream.wait_stream(torch_stream)
        with wp.ScopedDevice(self._wp_device), wp.ScopedStream(self._stream, sync_enter=False):
            graph = self._graphs.get(name)
            if graph is not None:
                wp.capture_launch(graph, stream=self._stream)
            else:
                fn()
        torch_stream.wait_stream(self._stream)

    # --- torch-side derivations -------------------------------------------------------

    def _derive(self) -> None:
        body_lin_vel_w(self._cvel[:, 1:], self.body_pos_w, self._subtree_com[:, self._root], self.body_lin_vel_w)
        # Flat contact list -> per-world flags (invalid slots contribute nothing).
        n, ngeom = self.num_envs, self._pair_code.shape[0]
        valid = self._slot < self._nacon[0]
        g = self._contact_geom.long().clamp_(0, ngeom - 1)
        code = self._pair_code[g[:, 0], g[:, 1]] * valid
        world = self._contact_world.long().clamp_(0, n - 1)
        # a self contact counts above g1.SELF_CONTACT_FORCE_N of normal force (sum of its pyramid's rows)
        adr = self._contact_efc.long()
        normal = (self._efc_force[world.unsqueeze(1), adr.clamp(min=0)] * (adr >= 0)).sum(1)
        code = torch.where(normal > g1.SELF_CONTACT_FORCE_N, code, code & ~CONTACT_SELF)
        flags = (code.unsqueeze(1) & self._bits).ne(0).int()
        self._contact_flags.zero_().index_add_(0, world, flags)
        self.foot_contact.copy_(self._contact_flags[:, :2] > 0)
        self.self_contact.copy_(self._contact_flags[:, 2] > 0)

    # --- the Sim interface ------------------------------------------------------------

    def reset(self, env_ids: Tensor, qpos: Tensor, qvel: Tensor) -> None:
        ids = torch.as_tensor(env_ids, device=self.device).long().reshape(-1)
        k = len(ids)
        nq, nv = self.qpos.shape[1], self.qvel.shape[1]
        if qpos.shape != (k, nq) or qvel.shape != (k, nv):
            raise ValueError(f"qpos/qvel must be ({k}, {nq}) and ({k}, {nv}), got {tuple(qpos.shape)}")
        self.qpos[ids] = qpos.to(self.device, torch.float32)
        self.qvel[ids] = qvel.to(self.device, torch.float32)
        for buf in (self._qacc_warmstart, self._qfrc_applied, self._xfrc_applied, self._time, self._ctrl):
            buf[ids] = 0
        self._overflow_bits[ids] = 0
        self.overflowed[ids] = False
        self._launch("forward", self._forward)
        self._derive()

    def step(self, targets: Tensor) -> None:
        if targets.shape != self._ctrl.shape:
            raise ValueError(f"targets must be {tuple(self._ctrl.shape)}, got {tuple(targets.shape)}")
        torch.sub(targets.to(self.device, torch.float32), self.encoder_bias, out=self._ctrl)
        self._launch("physics", self._physics)
        self.nan_reset.copy_(bad_worlds(self.qpos, self.qvel))
        self.overflowed |= (self._overflow_bits & self._overflow_mask) != 0
        any_nan, any_overflow = torch.stack([self.nan_reset.any(), self.overflowed.any()]).tolist()
        if any_nan:
            nan = self.nan_reset.clone()
            self.reset_nominal(nan.nonzero().squeeze(1))
            self.nan_reset.copy_(nan)
        else:
            self._derive()
        if any_overflow and self.on_overflow == "raise":
            raise SimOverflowError(self._overflow_message())

    def _overflow_message(self) -> str:
        worlds = self.overflowed.nonzero().squeeze(1).tolist()
        bits = 0
        for b in self._overflow_bits.tolist():
            bits |= b & self._overflow_mask
        names = [f.name for f in self._mjw.OverflowType if f.value and f.value & bits and f.name != "ALL"]
        return (
            f"mujoco-warp buffers overflowed ({', '.join(names) or 'unknown'}) in {len(worlds)} of "
            f"{self.num_envs} worlds (first: {worlds[:5]}); their physics is invalid. Raise sim.nconmax "
            f"(now {self.spec.nconmax}, contacts a world) or sim.njmax (now {self.spec.njmax}, "
            "constraint rows a world) in the spec."
        )

    def kick(self, env_ids: Tensor, dv: Tensor) -> None:
        """Add dv (n, 6) = [linear world (3), angular base frame (3)] to the base velocity, in place."""
        ids = torch.as_tensor(env_ids, device=self.device).long().reshape(-1)
        self.qvel[ids, :6] += dv.to(self.device, torch.float32)
        self._launch("com_vel", self._com_vel)
        self._derive()

    def set_foot_friction(self, env_ids: Tensor, friction: Tensor) -> None:
        ids = torch.as_tensor(env_ids, device=self.device).long().reshape(-1)
        f = torch.as_tensor(friction, device=self.device, dtype=torch.float32).reshape(-1).expand(len(ids))
        self._friction[ids.unsqueeze(1), self._feet, 0] = f.unsqueeze(1)
        self.foot_friction[ids] = f

    def set_com_offset(self, env_ids: Tensor, body: str, offset: Tensor) -> None:
        ids = torch.as_tensor(env_ids, device=self.device).long().reshape(-1)
        b = self.robot.body_ids([body])[0] + 1  # model index (world is 0)
        off = torch.as_tensor(offset, device=self.device, dtype=torch.float32).reshape(len(ids), 3)
        self._ipos[ids, b] = self._ipos0[b] + off
        rec = self.com_offset.setdefault(body, torch.zeros(self.num_envs, 3, device=self.device))
        rec[ids] = off

    def raw_physics_step(self, targets: Tensor) -> None:
        """Benchmark hook: ctrl = targets - bias and `mjw.step` x substeps (one CUDA graph), nothing else.

        No refresh, NaN or overflow check: the derived tensors go stale until the next `step`/`reset`.
        """
        torch.sub(targets.to(self.device, torch.float32), self.encoder_bias, out=self._ctrl)
        if self._stream is not None and self.spec.cuda_graph and "raw" not in self._graphs:
            with self._wp.ScopedDevice(self._wp_device), self._wp.ScopedCapture(stream=self._stream) as cap:
                self._raw()
            self._graphs["raw"] = cap.graph
        self._launch("raw", self._raw)

    def _raw(self) -> None:
        for _ in range(self.spec.substeps):
            self._mjw.step(self._m, self._d)

    def synchronize(self) -> None:
        """Wait for all queued device work (for timing)."""
        if self._stream is not None:
            self._wp.synchronize_device(self._wp_device)
            torch.cuda.synchronize(self.device)

    def close(self) -> None:
        self._graphs.clear()
