# https://lightning.ai/docs/pytorch/stable/api/lightning.pytorch.callbacks.ModelCheckpoint.html
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:04d}"
  monitor: val/acc_param
  mode: max
  save_top_k: 1
  save_last: true            # last.ckpt: what ckpt_path=... resumes from
  auto_insert_metric_name: false
  every_n_epochs: 1
