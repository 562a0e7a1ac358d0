# @package _global_
# The DeepCAD release's pretrained files -> ordinary checkpoints of this project:
# <out>/autoencoder.ckpt (and <out>/lgan.ckpt, which records the autoencoder by path and hash),
# what every task takes (ckpt=, ae_ckpt=). Every task also reads the .pth files as they are.
#   python -m deepcad_lit task=import_release ae=ckpt_epoch1000.pth [lgan=ckpt_epoch200000.pth] out=DIR
task_name: import_release
entry: deepcad_lit.tasks.import_release.run
ae: ???         # the release's autoencoder (its trainer's ckpt_epoch1000.pth)
lgan: null      # the release's latent GAN (ckpt_epoch200000.pth), optional
out: ???        # folder for autoencoder.ckpt and lgan.ckpt
