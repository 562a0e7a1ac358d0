# @package _global_
# Alt-Regr (Table 2): continuous parameters regressed (MSE on values in [-1, 1]), commands and
# the discrete parameters f, b, u by cross-entropy (supplement). The main job's recipe
# (main.yaml; ours.yaml says what of it and of budget=null) on the same network, the
# release's, with a regression head in place of the 257-way one (models/release.py: the
# head and the value embedding follow from the representation, quantized: false).
defaults:
  - main
  - _self_

model:
  # The recipe's two ordinal levers are for quantised levels, which regressed values do not
  # have: off here (either one left on is refused with this reason, not ignored).
  ordinal_sigma: 0.0          # no Gaussian targets over levels: the values' term is an MSE
  net:
    arg_embed_init: normal    # no table of levels to start: values enter through a Linear

method: Alt-Regr
tags: [autoencoder, ablation, regr]

data:
  representation: regr
  augment: false
budget: null       # the model's own schedule; budget=MINUTES bounds it (ours.yaml)
