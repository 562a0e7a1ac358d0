# @package _global_
# A checkpoint of the `release` architecture (model=autoencoder_release, or
# model=latent_gan_release, or one imported by task=import_release) -> the DeepCAD release's
# file format, which the release's code and every project that reads its files load.
#   python -m deepcad_lit task=export_release ckpt=AE.ckpt out=ckpt_epoch1000.pth
#   python -m deepcad_lit task=export_release ckpt=LGAN.ckpt out=ckpt_epoch200000.pth
task_name: export_release
entry: deepcad_lit.tasks.export_release.run
ckpt: ???       # an autoencoder (task=train) or latent GAN (task=train_lgan) checkpoint
out: ???        # the .pth file to write (a folder: the release's names in it)
