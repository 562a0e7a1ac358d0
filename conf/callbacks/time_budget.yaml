# Bound the fit by `budget` minutes (the root config's knob; null: no bound) and, where the
# model has no scheduler of its own (model.scheduler=null), size warm-up and decay to it.
time_budget:
  _target_: deepcad_lit.lit.callbacks.TimeBudget
  minutes: ${oc.select:budget,null}
  warmup: 0.05
  final: 0.05
  shape_lr: true
  warmup_steps: 0   # also warm up over at least this many steps (0: the share alone)
