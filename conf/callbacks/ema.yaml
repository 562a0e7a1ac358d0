# The default callbacks plus an exponential moving average of the weights (Lightning's
# WeightAveraging): validation, the checkpoints and the test use the averaged weights.
#   callbacks=ema [callbacks.ema.multi_avg_fn.decay=0.999]
defaults:
  - default
  - _self_

ema:
  _target_: lightning.pytorch.callbacks.WeightAveraging
  multi_avg_fn:
    _target_: torch.optim.swa_utils.get_ema_multi_avg_fn
    decay: 0.999
