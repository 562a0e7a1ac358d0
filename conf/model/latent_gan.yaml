# The latent GAN (supplement "Random generation"): generator and critic MLPs with 4 hidden
# layers of 512, noise 64, latents 256; WGAN-gp with 5 critic steps per generator step,
# penalty weight 10, Adam 2e-4 with beta1 0.5; 200,000 generator iterations as the full
# schedule. Batch 256: lgan_batch_size of the task. ae_ckpt / ae_sha256 are filled in by
# task=train_lgan.
_target_: deepcad_lit.lit.latent_gan.LatentGANModule
generator:
  _target_: deepcad_lit.models.latent_gan.LatentGenerator
  d_noise: 64
  d_z: 256
  d_hidden: 512
  n_hidden: 4
critic:
  _target_: deepcad_lit.models.latent_gan.LatentCritic
  d_z: ${model.generator.d_z}
  d_hidden: 512
  n_hidden: 4
lr: 2.0e-4
beta1: 0.5
beta2: 0.9
n_critic: 5
gp_weight: 10.0
iterations: 200000
# The generator's loss also gets validity_weight * E[-log P(valid)] of its samples' decoding
# by the frozen autoencoder (the release's command rules; lit/latent_gan.py).
# 0: off, the paper's GAN.
validity_weight: 0.0
