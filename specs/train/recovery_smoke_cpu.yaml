# A CPU smoke run of recovery_rt_d8 on the C MuJoCo backend: proves the pipeline, not a policy. No motion
# set (no download): fallen starts use the task's lying fallback. Point policy.hmp at a small HMP.
kind: train
extends: recovery_rt_d8.yaml
name: recovery_smoke_cpu
sim:
  backend: mujoco
  device: cpu
  num_envs: 32
task:
  motions: null
iterations: 10
save_interval: 5
evaluation: null  # the paper-size evaluation of the spec it extends is not a smoke run's
