name: speed_progression
title: Speed progression
description: >
  Forward speeds 0 to 3 m/s held 5 s each along a fixed heading; ranked on the speed RMSE while
  3.0 m/s is commanded. Paper (M_act 8): v̄ 2.87 m/s, RMSE 0.20 m/s, no falls at 3 m/s.
task: speed_progression
protocol: specs/protocols/speed_progression.yaml
primary: rmse@3.0
columns: [v_mean@3.0, fall_rate@3.0, action_rate@3.0, fall_rate]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
