# @package _global_
# Ours on the paper's own network (model=autoencoder: post-norm blocks, each parameter
# embedded to 256, z by one-key cross-attention), everything else Ours's recipe, its size too
# (128 / 2 + 2 / 256, d_z 256, no dropout, ordinal targets and start, Adam 2e-3, batch 64,
# the budget's schedule). The paper's ablations are of its own network and the six methods
# here run on the release's (main.yaml): this row beside Ours says what the network changes.
# The paper's own size and regularisation on top (~5x the step time):
#   ... +experiment=ours_paper model.net.d_model=256 model.net.n_layers_enc=4 \
#       model.net.n_layers_dec=4 model.net.dim_ff=512 model.net.dropout=0.1
defaults:
  - ours
  - override /model: autoencoder
  - _self_

method: Ours, paper's network
tags: [autoencoder, ours, paper_network]
