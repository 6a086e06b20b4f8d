name: recovery
title: Fall recovery
description: >
  Velocity tracking under 5 m/s sagittal or 3 m/s lateral kicks every 5 s, 1,024 rollouts of 30 s;
  ranked on the share of falls recovered. Paper: 98% recovered, upright again in 1.5 ± 0.6 s.
task: recovery
protocol: specs/protocols/recovery.yaml
primary: recovered_share
columns: [time_back_upright, falls_per_rollout, fall_rate]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
