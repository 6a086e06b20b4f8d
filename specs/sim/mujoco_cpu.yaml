# C MuJoCo on the CPU: the default backend, bitwise repeatable.
kind: run
name: mujoco_cpu
sim:
  backend: mujoco
  device: cpu
  num_envs: 64
  timestep: 0.005
  substeps: 4
  solver: {integrator: implicitfast, cone: pyramidal, solver: newton, iterations: 10, ls_iterations: 20}
