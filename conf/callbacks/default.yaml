# Keep the best checkpoint by val ACC_param (and the last), log the learning rate, show a
# rich progress bar, stop at the time budget (`budget=MINUTES`; none by default).
defaults:
  - model_checkpoint
  - learning_rate_monitor
  - rich_progress_bar
  - time_budget
  - _self_
