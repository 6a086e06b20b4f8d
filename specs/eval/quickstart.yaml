# The first thing to run: two built-in policies that need no training (a PD hold of the
# nominal pose; targets that follow the measured joints, i.e. damping only) on the CPU-sized
# velocity-tracking protocol.
# Neither balances the G1 for long: this shows what the tables look like, and the floor.
kind: eval
name: quickstart
sim:
  backend: mujoco
  device: cpu
protocols: [velocity_tracking_cpu64]
policies: [builtin:zero_action, builtin:hold_current]
out_dir: out
