# Every logged value, one row per step, in csv/metrics.csv: Lightning's CSVLogger whose writer
# keeps the file's own header, so the fit's and the test's rows share one file whichever
# process writes them (trainer=ddp_sim spawns new ones for each stage; lit/loggers.py).
csv:
  _target_: deepcad_lit.lit.loggers.RunCSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
  flush_logs_every_n_steps: 10   # a killed run loses at most 10 steps of rows (Lightning: 100)
