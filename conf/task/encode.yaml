# @package _global_
# The frozen autoencoder's z of every model of a split, into one h5 beside the checkpoint
# (<ckpt stem>.latents.<split>.h5: ids + z), computed once and reused.
#   python -m deepcad_lit task=encode ckpt=AE.ckpt [split=train] [data=...]
task_name: encode
entry: deepcad_lit.tasks.encode.run
ckpt: ???
split: train
device: cpu
overwrite: false
progress: true
