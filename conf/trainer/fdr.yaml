# Debug: one training and one validation and test batch (fast_dev_run), no checkpoints or
# logger output; a smoke test of the whole loop.
defaults:
  - default

fast_dev_run: true
max_epochs: 1
accelerator: cpu
devices: 1
