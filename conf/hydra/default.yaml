run:
  # DEEPCAD_RUN_STAMP: the time the processes of one torchrun agreed on (deepcad_lit/__main__.py)
  dir: ${paths.log_dir}/${task_name}/runs/${oc.env:DEEPCAD_RUN_STAMP,${now:%Y-%m-%d_%H-%M-%S}}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S}
  # the job number only: override values can be paths, which would nest folders
  subdir: ${hydra.job.num}
job:
  chdir: false
