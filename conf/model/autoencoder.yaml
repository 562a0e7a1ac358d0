# The DeepCAD autoencoder with the paper's configuration (section 3.2-3.4, supplement):
# 4 + 4 Transformer blocks (8 heads, feed-forward 512, dropout 0.1), d = z = 256, each of the
# n_args parameters embedded to 256 (the release: 64) out of 257 classes; eq. 3 with beta = 2;
# Adam 1e-3 with a linear warm-up over 2000 steps (gradient clipping 1.0: trainer).
# The network is sized for the data's representation (n_args, quantised or regression).
_target_: deepcad_lit.lit.autoencoder.CADAutoencoder
representation: ${data.representation}
beta: 2.0
label_smoothing: 0.0  # of the parameter term's 257-way CE (0: the paper's eq. 3)
ordinal_sigma: 0.0    # Gaussian targets over neighbouring levels, sigma in levels (0: one-hot)
tolerance: 3          # eta of ACC_param, levels

net:
  _target_: deepcad_lit.models.autoencoder.CADTransformer.from_representation
  representation: ${model.representation}
  d_model: 256
  n_heads: 8
  n_layers_enc: 4
  n_layers_dec: 4
  dim_ff: 512
  dropout: 0.1
  attn_dropout: 0.0   # dropout on attention weights: off (see models/autoencoder.py)
  d_z: 256
  arg_embed_dim: 256  # the paper's W_b; the release uses 64
  arg_embed_init: normal  # W_b's start: normal (nn.Embedding's) | ordinal (neighbouring levels
                          # start close: models/embedding.py); the parameters are the same

optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
  fused: true         # one fused kernel for all parameters (CPU and GPU)

scheduler:            # linear warm-up from lr/2000 to lr over total_iters steps, then flat
  _target_: torch.optim.lr_scheduler.LinearLR
  _partial_: true
  start_factor: 5.0e-4
  end_factor: 1.0
  total_iters: 2000
