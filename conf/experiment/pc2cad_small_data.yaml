# @package _global_
# Point cloud to CAD that generalises from a small real set (cad_json/0001's 1,266
# training clouds): the CPU network of pc2cad_cpu, and
# - a new cloud every epoch: 2,048 of a dense pool of 8,192 cached points per model
#   (points.n / points.subsample; the test clouds stay the data's standard 2,048-point cache);
# - augmentation: noise along the normal of a random amplitude up to 0.02 (the noisy test's
#   setting, so a training set spans clean to noisy) and Gaussian jitter of 0.002; no rotation
#   and no scale (z encodes the model's orientation and its sizes);
# - the frozen decoder's own cross-entropy of z_hat beside the MSE to z (encoder.decoder_loss:
#   what the decoder makes of z_hat is what is scored; at weight 1 it dominates the MSE);
# - the checkpoint kept by what is scored: validation ACC_cmd of the decoded sequences;
# - batch 32 (more updates in a short budget).
# Measured against pc2cad_cpu alone: 30 minutes, and a 5-minute lever table, 3 seeds a row:
# benchmarks/pc2cad_budget.py, docs/results.md's "Point cloud to CAD".
#   python -m deepcad_lit task=train_pc2cad +experiment=pc2cad_small_data ae_ckpt=AE data=shared0001 budget=30
defaults:
  - pc2cad_cpu
  - _self_

batch_size: 32
monitor: val/acc_cmd
monitor_mode: max
points:
  n: 8192
  subsample: 2048
  noise_up_to: 0.02
  jitter: 0.002
encoder:
  decoder_loss: 1.0
