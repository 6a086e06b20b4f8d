# Point-goal navigation (paper Sec. III-C, IV-A): the goal relative to the base is the task
# observation (command = [x, y, distance], heading frame, m); reward for reducing the distance;
# a new goal when the current one is reached. 5,500 PPO iterations in the paper. Ring radii,
# reach radius, timeout and weights are hmpzoo's choices (the paper does not give them).
kind: task
name: navigation
episode_length_s: 20.0
reach_radius_m: 0.5            # as in the navigation protocol
goals:                         # uniform over the ring's area, any direction
  min_radius_m: 1.0
  max_radius_m: 5.0
  initial_max_radius_m: 2.0    # curriculum (hmpzoo's choice): the ring grows to 5 m ...
curriculum_iterations: 1000    # ... over the first 1,000 of the paper's 5,500 iterations
goal_timeout_s: 10.0           # an unreached goal is replaced after this
rewards:
  progress: 1.0                # per m of distance decrease
  progress_clip_mps: 4.0
  reach: 1.0
  flat_orientation: -1.0
  action_rate: -0.01
  fall: -10.0
