# Velocity tracking over the HMP distilled with the straight-through estimator instead of the rotation
# trick (paper Sec. V-D: lin RMSE 0.49 m/s, ang RMSE 0.95 rad/s, falls 10.2%).
kind: train
extends: velocity_rt_d8.yaml
name: velocity_ste_d8
policy:
  hmp: runs/hmp_ste/hmp
  estimator: ste
