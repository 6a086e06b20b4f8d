# Forward-speed progression at a fixed heading (paper Sec. IV-C, Table "RVQ depth").
# Paper, M_act 1/2/3/5/8: v at 3.0 = 0.00/0.07/2.88/2.95/2.87 m/s; RMSE@3 = 3.00/2.94/0.21/0.18/0.20;
# falls@3 = 0.2/0.1/0/0/0 %; action rate@3 = 0.039/0.031/0.102/0.092/0.130.
# One result per policy (one active depth); the report overlays several results.
kind: protocol
name: speed_progression
version: "2"
description: >
  1,024 rollouts; commanded forward speed v* = 0, 0.5, ..., 3.0 m/s along a fixed
  world heading, each held 5 s; yaw-rate command from a proportional heading
  controller; lateral command 0. Rows: one per rollout and v*.
task: speed_progression
seed: 1
num_envs: 1024
duration_s: 35.0
key_columns: [env]
speed_progression:
  speeds_mps: [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
  hold_s: 5.0
  settle_s: 1.0            # the paper does not say; hmpzoo leaves the first second of each hold out
  heading_rad: 0.0
  heading_gain: 1.0        # the paper does not give the gain; hmpzoo's choice
  max_yaw_rate_radps: 1.0
metrics:
  - name: v_mean@0.5
    table: speed
    column: v_mean_mps
    where: {v_target_mps: 0.5}
    definition: mean speed along the target heading over the non-fallen, settled steps of the 0.5 m/s hold
    unit: m/s
    direction: none
  - name: v_mean@1.5
    table: speed
    column: v_mean_mps
    where: {v_target_mps: 1.5}
    definition: as v_mean@0.5, for the 1.5 m/s hold
    unit: m/s
    direction: none
  - name: v_mean@3.0
    table: speed
    column: v_mean_mps
    where: {v_target_mps: 3.0}
    definition: as v_mean@0.5, for the 3.0 m/s hold
    unit: m/s
    direction: higher
  - name: rmse@3.0
    table: speed
    column: lin_vel_rmse_mps
    where: {v_target_mps: 3.0}
    definition: planar velocity RMSE against (v*, 0) in the target-heading frame over the 3.0 m/s hold
    unit: m/s
    direction: lower
  - name: fall_rate@3.0
    table: speed
    column: fell
    stat: rate
    where: {v_target_mps: 3.0}
    definition: share of rollouts fallen (torso tilt > 70 deg) at some step of the 3.0 m/s hold
    unit: "%"
    direction: lower
  - name: action_rate@3.0
    table: speed
    column: action_rate
    where: {v_target_mps: 3.0}
    definition: mean |a_t - a_{t-1}| (L2, joint actions) over the 3.0 m/s hold
    unit: "1"
    direction: lower
  - name: fall_rate
    column: fell
    stat: rate
    definition: share of rollouts that fall at some step of the whole progression
    unit: "%"
    direction: lower
