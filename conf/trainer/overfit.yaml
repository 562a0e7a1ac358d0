# Debug: train (and validate) on the same few batches again and again; the loss should go to 0.
defaults:
  - default

overfit_batches: 3
max_epochs: 20
