# @package _global_
# Alt-Rel (Table 2): curve positions relative to the previous curve (deepcad_lit.data.variants).
defaults:
  - override /model: autoencoder

method: Alt-Rel
tags: [autoencoder, ablation, rel]

data:
  representation: rel
  augment: false
budget: null       # the paper's schedule (1000 epochs); budget=MINUTES bounds it
