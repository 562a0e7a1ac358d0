# Point cloud to CAD (the supplement): PointNet++ (single-scale set abstraction at 512 / 256 /
# 128 centres, radii 0.1 / 0.2 / 0.4, a global level, an MLP to the autoencoder's d_z with
# tanh) regressing the frozen autoencoder's z with MSE; Adam 1e-4. The latent size comes from
# the autoencoder (the network is a partial: the module gives it out_dim). The MLP widths and
# the ball size k are ours (the supplement gives neither).
# How it runs on CPU (deepcad_lit/models/pointnet2.py's doc): farthest point sampling and the
# ball query are numba-compiled loops with the torch loops' results (the same indices and
# neighbours; compiled once, cached on disk), each level's first Linear runs before grouping,
# each ReLU in place on its BatchNorm's output: the same network, and the recipe's training
# step (+experiment=pc2cad_scanlike, batch 32, data loading included) ~1.5x faster on a
# 2-core AMD EPYC at 1 or 2 threads (benchmarks/pc2cad.py --step-only --profile --levers;
# benchmarks/results/pc2cad/encoder_step_speed.json). DEEPCAD_LIT_NATIVE=0 in the
# environment forces the torch loops (as it does the Chamfer distances' torch path).
_target_: deepcad_lit.lit.pc2cad.PointCloudEncoderModule
ae_ckpt: ${ae_ckpt}
use_normals: false      # xyz only (a scan has no normals); true needs net.in_features=3
acc_every_n_epochs: 5   # val ACC_cmd / ACC_param through the decoder every this many epochs
tolerance: 3
decoder_loss: 0.0       # ours: + this x the frozen decoder's cross-entropy of z_hat (0: MSE only)
validity_weight: 0.0    # ours: + this x -log P(valid) of z_hat's decoded commands (0: off)

net:
  _target_: deepcad_lit.models.pointnet2.PointNet2Encoder
  _partial_: true
  in_features: 0
  centres: [512, 256, 128]
  radii: [0.1, 0.2, 0.4]
  k: 32
  mlps: [[32, 32, 64], [64, 64, 128], [128, 128, 256], [256, 512, 1024]]
  head: [512, 256]
  dropout: 0.0

optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4

scheduler: null
