# A CPU smoke run of HMP distillation on the SYNTHETIC motion set: proves the pipeline, not a model.
# Give the expert on the command line, e.g. after `hmpzoo train specs/train/expert_smoke_cpu.yaml`:
#   hmpzoo train specs/train/hmp_smoke_cpu.yaml --set expert=runs/expert_smoke_cpu/policy
kind: distill
extends: hmp_rt.yaml
name: hmp_smoke_cpu
sim:
  backend: mujoco
  device: cpu
  num_envs: 16
expert: runs/expert_smoke_cpu/policy
task:
  motions: specs/motions/synthetic_tiny.yaml
rollout_steps: 24
minibatches: 2
iterations: 20
save_interval: 10
converged_window: 10
evaluation: null  # hmp_rt's paper-size evaluation is not a smoke run's
