# mujoco-warp on a CUDA GPU, the control step captured as a CUDA graph.
kind: run
extends: mujoco_cpu.yaml
name: warp_gpu
sim:
  backend: warp
  device: cuda
  num_envs: 4096
