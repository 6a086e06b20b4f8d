name: tracking_fidelity
title: Tracking fidelity
description: >
  Motion imitation on the motion set, 1,024 rollouts of 30 s: the expert alone, or the reference
  encoder driving the HMP. Paper: body position error 62.2 mm (expert) vs 62.4 mm (HMP).
task: tracking_fidelity
protocol: specs/protocols/tracking_fidelity.yaml
primary: body_pos_error
columns: [body_orient_error, joint_pos_error, action_rate, termination_rate]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
requires_hmp: false
