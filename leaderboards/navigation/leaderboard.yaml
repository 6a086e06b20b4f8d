name: navigation
title: Point-goal navigation
description: >
  Scripted goal sequences (slalom, circle, high-curvature zigzag), 1,024 rollouts; ranked on the
  seconds per reached goal. Paper: a goal every 1.4 s at about 2 m/s, falls 4.2%.
task: navigation
protocol: specs/protocols/navigation.yaml
primary: seconds_per_goal
columns: [mean_speed, goals_reached, fall_rate]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
