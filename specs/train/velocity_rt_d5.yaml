# Velocity tracking with only the first 5 of the HMP's 8 stages selectable (paper Sec. V-B, RVQ depth).
kind: train
extends: velocity_rt_d8.yaml
name: velocity_rt_d5
policy:
  active_depth: 5
