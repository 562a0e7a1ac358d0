# Not in the default list: add with callbacks=[default,early_stopping] or +callbacks/early_stopping.
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/acc_param
  mode: max
  patience: 50
