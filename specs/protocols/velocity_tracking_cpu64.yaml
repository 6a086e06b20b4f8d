# velocity_tracking with 64 rollouts instead of 1,024 (CPU-sized; the authors' own check used 64 envs, seed 1).
extends: velocity_tracking.yaml
name: velocity_tracking_cpu64
num_envs: 64
