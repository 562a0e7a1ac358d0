# @package _global_
# Ours+Aug (Table 2): Ours, its training split augmented by mixing sketch-extrude pairs of
# other models (deepcad_lit.data.augment, probability data.augment_p). The main job's recipe
# (main.yaml; what ours.yaml says of it and of budget=null holds here).
defaults:
  - main
  - _self_

method: Ours+Aug
tags: [autoencoder, ours, augment]

data:
  representation: ours
  augment: true
budget: null       # the model's own schedule; budget=MINUTES bounds it (ours.yaml)
