# tracking_fidelity with 64 rollouts instead of 1,024 (CPU-sized).
extends: tracking_fidelity.yaml
name: tracking_fidelity_cpu64
num_envs: 64
