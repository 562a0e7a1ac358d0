# @package _global_
# Alt-ArcMid (Table 2): an arc by its end and mid points instead of sweep angle and direction
# (lossy: deepcad_lit.data.variants). The main job's recipe (main.yaml; ours.yaml says what of
# it and of budget=null). The mid point's levels get ordinal targets and start like any other
# quantised continuous parameter; b and u stay one-hot (f is no parameter here).
defaults:
  - main
  - _self_

method: Alt-ArcMid
tags: [autoencoder, ablation, arcmid]

data:
  representation: arcmid
  augment: false
budget: null       # the model's own schedule; budget=MINUTES bounds it (ours.yaml)
