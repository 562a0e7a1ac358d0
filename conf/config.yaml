# The root config. `python -m deepcad_lit` is the main job (task=main: train, evaluate,
# generate, report) on the built-in procedural data; `task=NAME` picks another job,
# `+experiment=NAME` an experiment (appended last, so it overrides everything; there is no
# experiment by default).
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: procedural
  - model: autoencoder_release    # the release's network; model=autoencoder: the paper's
  - trainer: cpu
  - callbacks: default
  - logger: default
  # after the groups it may override (a task's own trainer or callback settings)
  - task: main
  - optional local: default

seed: 0
# Wall-clock minutes for the run (null: the schedule's own length). Bounds any training
# task; the main job splits it between its stages.
budget: null
# torch's threads for the training tasks (task=main, train, train_lgan, train_pc2cad,
# equal_budget): auto = one per core that is free at start (sampled for 0.4 s; a core
# another process keeps busy is left out and the process pinned to the free ones; on a quiet
# machine torch's own), N = N threads, torch = torch's own threads unpinned.
# OMP_NUM_THREADS in the environment wins over auto.
threads: auto
