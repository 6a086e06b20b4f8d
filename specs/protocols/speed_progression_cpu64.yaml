# speed_progression with 64 rollouts instead of 1,024 (CPU-sized).
extends: speed_progression.yaml
name: speed_progression_cpu64
num_envs: 64
