# Keep the best checkpoint by val ACC_param (and last.ckpt after every epoch), log the learning rate, show a
# rich progress bar, stop at the time budget (`budget=MINUTES`; none by default).
defaults:
  - model_checkpoint
  - learning_rate_monitor
  - rich_progress_bar
  - time_budget
  - last_checkpoint
  - _self_
