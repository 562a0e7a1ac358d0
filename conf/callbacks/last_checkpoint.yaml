# last.ckpt after every epoch, whatever the monitored value does: Lightning's own save_last
# writes it only when model_checkpoint saves a new best, so after the best epoch a resume
# would go back to it. (Same file name: model_checkpoint's save_last writes the same state.)
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  enable_version_counter: false
