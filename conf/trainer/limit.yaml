# Debug: a fraction of every split and a few epochs.
defaults:
  - default

max_epochs: 3
limit_train_batches: 0.2
limit_val_batches: 0.2
limit_test_batches: 0.2
