name: velocity_tracking
title: Velocity tracking
description: >
  Task policies following random velocity commands over the final command range
  (vx in [-1, 3], vy in [-1, 1] m/s, yaw rate in [-3, 3] rad/s), 1,024 rollouts of 30 s, all 8 RVQ stages.
  Paper (RT): linear RMSE 0.46 ± 0.15 m/s, angular RMSE 1.03 ± 0.46 rad/s, falls 2.1%.
task: velocity_tracking
protocol: specs/protocols/velocity_tracking.yaml
primary: lin_vel_rmse
columns: [ang_vel_rmse, fall_rate]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
