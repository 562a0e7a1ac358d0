# @package _global_
# The latent GAN with the supplement's settings (python -m deepcad_lit +experiment=lgan
# ae_ckpt=AE.ckpt): the same as task=train_lgan.
defaults:
  - override /task: train_lgan
  - override /model: latent_gan
method: l-GAN
tags: [latent_gan]
