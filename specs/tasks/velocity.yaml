# Velocity tracking (paper Sec. III-C, IV-A): planar and yaw velocity commands in the base frame,
# resampled periodically; a curriculum widens the range from forward walking to the paper's final
# range vx in [-1, 3], vy in [-1, 1] m/s, wz in [-3, 3] rad/s. The paper trains 4,500 PPO iterations;
# it does not give the curriculum's length or the reward weights (hmpzoo's choices below).
kind: task
name: velocity
episode_length_s: 20.0
resample_s: 10.0
initial:                       # forward walking
  vx: [0.0, 1.0]
  vy: [0.0, 0.0]
  wz: [0.0, 0.0]
final:                         # the paper's final range
  vx: [-1.0, 3.0]
  vy: [-1.0, 1.0]
  wz: [-3.0, 3.0]
curriculum_iterations: 1500    # linear widening over the first third of training
standing_share: 0.0
rewards:
  track_lin_vel: 1.0
  track_ang_vel: 0.5
  lin_vel_std: 0.5
  ang_vel_std: 0.5
  flat_orientation: -1.0
  action_rate: -0.01
  fall: -10.0
