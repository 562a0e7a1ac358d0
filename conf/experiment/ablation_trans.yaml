# @package _global_
# Alt-Trans (Table 2): the extrusion also carries the loop's start point (s_x, s_y), so
# n_args = 18; the network is sized from the representation (CADTransformer.from_representation).
defaults:
  - override /model: autoencoder

method: Alt-Trans
tags: [autoencoder, ablation, trans]

data:
  representation: trans
  augment: false
budget: null       # the paper's schedule (1000 epochs); budget=MINUTES bounds it
