# A CPU smoke run of the joint-space baseline on the C MuJoCo backend.
kind: train
extends: velocity_joint_baseline.yaml
name: velocity_joint_smoke_cpu
sim:
  backend: mujoco
  device: cpu
  num_envs: 32
iterations: 10
save_interval: 5
evaluation: null  # the paper-size evaluation of the spec it extends is not a smoke run's
