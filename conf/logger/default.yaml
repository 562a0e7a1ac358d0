# TensorBoard (tensorboard --logdir logs) and a CSV file of every logged value.
defaults:
  - tensorboard
  - csv
  - _self_
