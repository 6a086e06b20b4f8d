# What every phase-3 task run shares (paper Sec. III-C, IV-A): 4,096 envs on the GPU, rsl-rl PPO with the
# expert's settings, observation noise and dynamics randomization kept. A base to extend, not a run: it
# has no `policy:` (velocity_rt_d8.yaml adds the code policy, velocity_joint_baseline.yaml the baseline).
# The task keys are those of specs/tasks/velocity.yaml (its defaults; a test keeps them equal).
kind: train
name: velocity_base
seed: 1
sim:
  backend: warp
  device: cuda
  num_envs: 4096
task:
  name: velocity
algorithm:
  num_steps_per_env: 24
  learning_rate: 1.0e-3
iterations: 4500               # the paper's velocity-tracking run
save_interval: 100
# the saved policy on the paper-size velocity_tracking protocol every 500 iterations (eval_log.csv, eval_curves.png)
evaluation: {protocol: velocity_tracking, interval: 500}
