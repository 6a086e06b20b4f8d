"""Simulation section of a spec: backend, device, batch size, integrator and solver."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, PositiveInt, model_validator

from hmpzoo.specs.base import Spec


class SolverSpec(Spec):
    integrator: Literal["implicitfast", "euler", "implicit", "rk4"] = "implicitfast"
    cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    solver: Literal["newton", "cg", "pgs"] = "newton"
    iterations: PositiveInt = 10
    ls_iterations: PositiveInt = 20


class SimSpec(Spec):
    """Batched simulation. The same spec runs on either backend; only speed differs."""

    backend: Literal["mujoco", "warp"] = "mujoco"
    device: str = Field("cpu", description="'cpu' or 'cuda[:i]'; the mujoco backend runs on the CPU only")
    num_envs: PositiveInt = 64
    timestep: float = Field(0.005, gt=0, description="physics step in seconds")
    substeps: PositiveInt = Field(4, description="physics steps per control step (50 Hz at 0.005 s)")
    solver: SolverSpec = SolverSpec()
    threads: int = Field(0, ge=0, description="mujoco backend: worker threads (0: one per core)")
    nconmax: PositiveInt = Field(96, description="warp backend: contacts per world (a G1 lying flat: ~60)")
    njmax: PositiveInt = Field(384, description="warp backend: constraint rows per world")
    cuda_graph: bool = Field(True, description="warp backend: capture the control step as a CUDA graph")

    @model_validator(mode="after")
    def _cpu_for_mujoco(self) -> SimSpec:
        if self.backend == "mujoco" and self.device != "cpu":
            raise ValueError(f"the mujoco backend runs on the CPU, not {self.device!r}; use backend: warp")
        return self

    @property
    def control_dt(self) -> float:
        return self.timestep * self.substeps
