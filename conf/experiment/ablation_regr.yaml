# @package _global_
# Alt-Regr (Table 2): continuous parameters regressed (MSE on values in [-1, 1]), commands and
# the discrete parameters f, b, u by cross-entropy (supplement). The regression head and the
# value embedding follow from the representation (quantized: false).
defaults:
  - override /model: autoencoder

model:
  ordinal_sigma: 0.0   # regressed values have no levels for ordinal targets (a recipe such as
                       # +experiment=main before this one may set them)

method: Alt-Regr
tags: [autoencoder, ablation, regr]

data:
  representation: regr
  augment: false
budget: null       # the paper's schedule (1000 epochs); budget=MINUTES bounds it
