# Velocity tracking in the final command range (paper Sec. IV-B, Table "velocity tracking").
# Paper (RT, M_act 8): lin RMSE 0.46 +/- 0.15 m/s, ang RMSE 1.03 +/- 0.46 rad/s, falls 2.1 %.
kind: protocol
name: velocity_tracking
version: "2"
description: >
  1,024 rollouts x 30 s of random velocity commands in the final training range,
  no noise, pushes or randomization. Falls (torso tilt > 70 deg) end a rollout's
  scored steps.
task: velocity_tracking
seed: 1
num_envs: 1024
duration_s: 30.0
key_columns: [env]
velocity_tracking:
  commands:
    vx_mps: {low: -1.0, high: 3.0}
    vy_mps: {low: -1.0, high: 1.0}
    wz_radps: {low: -3.0, high: 3.0}
    resample_s: 5.0          # the paper does not say; hmpzoo's choice
    standing_share: 0.0
  active_depth: 8
metrics:
  - name: lin_vel_rmse
    column: lin_vel_rmse_mps
    definition: >
      per rollout sqrt(mean over steps before its first fall of (vx - vx*)^2 + (vy - vy*)^2),
      base frame; mean (+/- std) over rollouts
    unit: m/s
    direction: lower
  - name: ang_vel_rmse
    column: ang_vel_rmse_radps
    definition: per rollout sqrt(mean over steps before its first fall of (wz - wz*)^2); mean over rollouts
    unit: rad/s
    direction: lower
  - name: fall_rate
    column: fell
    stat: rate
    definition: share of rollouts whose torso tilt exceeds 70 deg at some step
    unit: "%"
    direction: lower
