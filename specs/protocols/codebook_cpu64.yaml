# codebook with 64 rollouts instead of 1,024 (CPU-sized).
extends: codebook.yaml
name: codebook_cpu64
num_envs: 64
