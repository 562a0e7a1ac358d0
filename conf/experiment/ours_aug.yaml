# @package _global_
# Ours+Aug (Table 2): Ours, its training split augmented by mixing sketch-extrude pairs of
# other models (deepcad_lit.data.augment, probability data.augment_p).
defaults:
  - override /model: autoencoder

method: Ours+Aug
tags: [autoencoder, ours, augment]

data:
  representation: ours
  augment: true
budget: null       # the paper's schedule (1000 epochs); budget=MINUTES bounds it
