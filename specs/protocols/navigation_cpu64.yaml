# navigation with 64 rollouts instead of 1,024 (CPU-sized).
extends: navigation.yaml
name: navigation_cpu64
num_envs: 64
