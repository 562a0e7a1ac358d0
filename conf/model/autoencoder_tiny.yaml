# A small autoencoder for tests and smoke runs: the paper's architecture, narrower and
# shallower, a short warm-up. Overfits 64 real models in 200 steps (tests/test_lit_autoencoder.py).
defaults:
  - autoencoder
  - _self_

net:
  d_model: 64
  n_heads: 4
  n_layers_enc: 2
  n_layers_dec: 2
  dim_ff: 128
  dropout: 0.0
  d_z: 64
  arg_embed_dim: 16

optimizer:
  lr: 5.0e-3

scheduler:
  start_factor: 0.05
  total_iters: 20
