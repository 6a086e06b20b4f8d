# A CPU smoke run of navigation_rt_d8 on the C MuJoCo backend: proves the pipeline, not a policy. Point
# policy.hmp at a small HMP (tests save a tiny one and pass --set policy.hmp=...).
kind: train
extends: navigation_rt_d8.yaml
name: navigation_smoke_cpu
sim:
  backend: mujoco
  device: cpu
  num_envs: 32
iterations: 10
save_interval: 5
evaluation: null  # the paper-size evaluation of the spec it extends is not a smoke run's
