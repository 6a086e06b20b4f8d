# Velocity tracking by code selection over the rotation-trick HMP, all 8 stages active (paper Sec. IV-B:
# lin RMSE 0.46 m/s, ang RMSE 1.03 rad/s, falls 2.1%). The HMP is the distillation run's export; the zoo
# will name it by id once published.
kind: train
extends: velocity_base.yaml
name: velocity_rt_d8
policy:
  type: code
  hmp: runs/hmp_rt/hmp
  estimator: rotation
  active_depth: 8
