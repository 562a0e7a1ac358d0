# The root config. `python -m deepcad_lit` trains the autoencoder on the built-in
# procedural data; `task=NAME` picks another job, `+experiment=NAME` an experiment
# (appended last, so it overrides everything; there is no experiment by default).
defaults:
  - _self_
  - task: train
  - paths: default
  - hydra: default
  - data: procedural
  - model: autoencoder
  - trainer: cpu
  - callbacks: default
  - logger: default
  - optional local: default

seed: 0
