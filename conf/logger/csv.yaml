csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
  flush_logs_every_n_steps: 10   # a killed run loses at most 10 steps of rows (Lightning: 100)
