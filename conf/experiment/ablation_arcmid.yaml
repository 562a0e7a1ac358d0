# @package _global_
# Alt-ArcMid (Table 2): an arc by its end and mid points instead of sweep angle and direction.
defaults:
  - override /model: autoencoder

method: Alt-ArcMid
tags: [autoencoder, ablation, arcmid]

data:
  representation: arcmid
  augment: false
budget: null       # the paper's schedule (1000 epochs); budget=MINUTES bounds it
