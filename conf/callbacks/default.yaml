# Keep the best checkpoint by val ACC_param (and the last), log the learning rate, show a
# rich progress bar.
defaults:
  - model_checkpoint
  - learning_rate_monitor
  - rich_progress_bar
  - _self_
