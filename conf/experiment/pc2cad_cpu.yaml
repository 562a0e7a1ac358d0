# @package _global_
# Point cloud to CAD on a CPU budget: the same levels (512 / 256 / 128 centres, radii 0.1 /
# 0.2 / 0.4), 16 points a ball and half-width MLPs (on one CPU thread a training step is
# ~6x, a forward ~3x faster than model=pc2cad: benchmarks/pc2cad.py), batch 32 (batch_size=32)
# and a larger learning rate for a short
# run. What the 30-minute real-data run used:
#   python -m deepcad_lit task=train_pc2cad +experiment=pc2cad_cpu ae_ckpt=... data=shared0001
encoder:
  net:
    k: 16
    mlps: [[16, 16, 32], [32, 32, 64], [64, 64, 128], [128, 256, 512]]
    head: [256, 256]
  optimizer:
    lr: 1.0e-3
  acc_every_n_epochs: 2
