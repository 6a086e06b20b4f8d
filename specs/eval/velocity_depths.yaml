# Velocity tracking and speed progression of the task policies at every active depth the paper
# reports (RT: M_act 1, 2, 3, 5, 8; STE: 8), and the joint-space baseline.
kind: eval
name: velocity_depths
sim: {backend: warp, device: cuda}
protocols: [velocity_tracking, speed_progression]
policies:
  - runs/velocity_rt_d1/policy
  - runs/velocity_rt_d2/policy
  - runs/velocity_rt_d3/policy
  - runs/velocity_rt_d5/policy
  - runs/velocity_rt_d8/policy
  - runs/velocity_ste_d8/policy
  - runs/velocity_joint_baseline/policy
out_dir: out
