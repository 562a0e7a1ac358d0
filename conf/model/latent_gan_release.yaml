# The DeepCAD release's latent GAN, exactly (format.md section 8): generator and critic MLPs
# of THREE hidden layers of 512 (the supplement says four), LeakyReLU 0.01 (torch's default
# slope), a tanh on the generator's output (the autoencoder's z is a tanh too). Its
# checkpoints load from and export to the release's ckpt_epoch200000.pth. The rest is
# model=latent_gan's (WGAN-gp, 5 critic steps, penalty 10, Adam 2e-4 betas (0.5, 0.9)).
defaults:
  - latent_gan
  - _self_

generator:
  n_hidden: 3
  slope: 0.01
  tanh: true
critic:
  n_hidden: 3
  slope: 0.01
