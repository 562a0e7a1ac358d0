# @package _global_
# The models along the line between two models' latents, and one strip image.
#   python -m deepcad_lit task=interpolate ckpt=AE.ckpt a=ID b=ID [k=8] [data=...]
task_name: interpolate
entry: deepcad_lit.tasks.interpolate.run
ckpt: ???
a: ???
b: ???
k: 8
out: null          # null: <run dir>/interpolation
size: 256
code: true         # step_NN.py beside each STEP: the build123d script that rebuilds it
workers: null
timeout: 30
progress: true
