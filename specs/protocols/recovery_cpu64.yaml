# recovery with 64 rollouts instead of 1,024 (CPU-sized).
extends: recovery.yaml
name: recovery_cpu64
num_envs: 64
