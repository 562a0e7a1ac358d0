# @package _global_
# Alt-Trans (Table 2): the extrusion also carries the loop's start point (s_x, s_y), so
# n_args = 18; the network is sized from the representation (from_representation). The main
# job's recipe (main.yaml; ours.yaml says what of it and of budget=null).
defaults:
  - main
  - _self_

method: Alt-Trans
tags: [autoencoder, ablation, trans]

data:
  representation: trans
  augment: false
budget: null       # the model's own schedule; budget=MINUTES bounds it (ours.yaml)
