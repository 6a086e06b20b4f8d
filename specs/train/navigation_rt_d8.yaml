# Point-goal navigation by code selection over the rotation-trick HMP, 8 stages (paper: 5,500 iterations).
# Task keys: specs/tasks/navigation.yaml (its defaults).
kind: train
extends: velocity_rt_d8.yaml
name: navigation_rt_d8
task:
  name: navigation
iterations: 5500
evaluation: {protocol: navigation, interval: 500}  # the paper-size navigation protocol, every 500 iterations
