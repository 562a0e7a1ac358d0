# DDP simulated on the CPU: 2 processes (spawned, gloo backend), to test distributed code
# paths without GPUs. The batch size is per process.
defaults:
  - default

strategy: ddp_spawn         # gloo on CPU
accelerator: cpu
devices: 2
