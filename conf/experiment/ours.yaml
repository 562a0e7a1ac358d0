# @package _global_
# Ours (paper Table 2): the release's 60x17 vector, quantised parameters, no augmentation.
#   python -m deepcad_lit +experiment=ours [data=deepcad data.root=...]
defaults:
  - override /model: autoencoder

method: Ours
tags: [autoencoder, ours]

data:
  representation: ours
  augment: false
budget: null       # the paper's schedule (1000 epochs); budget=MINUTES bounds it
