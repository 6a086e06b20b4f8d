# The joint-space baseline: the same velocity task and settings, a Gaussian PPO policy acting on joint
# targets directly (no HMP; its own history encoder, trained from scratch). Not in the paper.
kind: train
extends: velocity_base.yaml
name: velocity_joint_baseline
policy:
  type: joint
  history: {length: 10, out_dim: 128}
  hidden_dims: [512, 256, 128]
  init_std: 1.0
