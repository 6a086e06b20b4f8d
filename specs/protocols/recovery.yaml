# Fall-recovery velocity tracking under repeated kicks (paper Sec. IV-B).
# Paper: 98 % of falls recovered, upright again in 1.5 +/- 0.6 s.
kind: protocol
name: recovery
version: "2"
description: >
  1,024 rollouts x 30 s of velocity tracking; every 5 s (from t = 5 s) an
  instantaneous base-velocity change of 5 m/s sagittal or 3 m/s lateral (axis and
  sign at random). Falling is not terminal. A fall starts when torso tilt exceeds
  70 deg and ends when the robot is upright (tilt < 30 deg and pelvis > 0.5 m).
task: recovery
seed: 1
num_envs: 1024
duration_s: 30.0
key_columns: [env]
recovery:
  commands:
    vx_mps: {low: -1.0, high: 3.0}
    vy_mps: {low: -1.0, high: 1.0}
    wz_radps: {low: -3.0, high: 3.0}
    resample_s: 5.0
  kicks:
    - {axis: sagittal, speed_mps: 5.0}
    - {axis: lateral, speed_mps: 3.0}
  kick_choice: random
  kick_interval_s: 5.0
  first_kick_s: 5.0
  recovery_window_s: 5.0
  active_depth: 8
metrics:
  - name: recovered_share
    column: recovered
    denominator: falls_counted
    stat: ratio
    scale: 100.0
    definition: >
      falls followed by an upright posture within 5 s / falls whose 5 s window lies
      inside the rollout, pooled over rollouts (CI resamples rollouts)
    unit: "%"
    direction: higher
  - name: time_back_upright
    table: falls
    column: recovery_time_s
    where: {recovered: true}
    definition: seconds from a fall's start to the first upright step, over falls recovered within the window (+/- std)
    unit: s
    direction: lower
  - name: falls_per_rollout
    column: falls
    definition: falls a rollout (a kick may cause at most one until the robot is upright again)
    unit: "1"
    direction: lower
  - name: fall_rate
    column: fell
    stat: rate
    definition: share of rollouts that fall at least once
    unit: "%"
    direction: lower
