# DDP simulated on the CPU: 2 processes (spawned, gloo backend), to test distributed code
# paths without GPUs. The batch size is per process.
defaults:
  - default

strategy:                   # Lightning's "ddp_spawn" (gloo on CPU), its mean of a count exact
  _target_: deepcad_lit.lit.strategies.DDPStrategy
  start_method: spawn
accelerator: cpu
devices: 2
