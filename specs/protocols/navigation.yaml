# Point-goal navigation on scripted goal sequences (paper Sec. IV-B).
# Paper: a goal every 1.4 s, mean speed about 2 m/s, falls 4.2 %.
kind: protocol
name: navigation
version: "2"
description: >
  1,024 rollouts x 30 s; rollout i follows goal sequence i mod 3 (slalom, circle,
  high-curvature zigzag), goals given one at a time in the start frame; a goal is
  reached within 0.5 m, and the sequence repeats from the current pose.
task: navigation
seed: 1
num_envs: 1024
duration_s: 30.0
key_columns: [env]
navigation:
  reach_radius_m: 0.5
  repeat: true
  sequences:
    - {name: slalom, kind: slalom, count: 12, spacing_m: 2.5, amplitude_m: 1.0}
    - {name: circle, kind: circle, count: 8, radius_m: 3.0}
    - {name: high_curvature, kind: zigzag, count: 12, spacing_m: 2.5, turn_deg: 120.0}
metrics:
  - name: seconds_per_goal
    column: time_to_last_goal_s
    denominator: goals_reached
    stat: ratio
    definition: total time until each rollout's last reached goal / total goals reached, pooled over rollouts
    unit: s
    direction: lower
  - name: mean_speed
    column: mean_speed_mps
    definition: per rollout mean planar base speed over the steps before its first fall; mean over rollouts
    unit: m/s
    direction: higher
  - name: goals_reached
    definition: goals reached a rollout, mean over rollouts
    unit: "1"
    direction: higher
  - name: fall_rate
    column: fell
    stat: rate
    definition: share of rollouts whose torso tilt exceeds 70 deg at some step
    unit: "%"
    direction: lower
