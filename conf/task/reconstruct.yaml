# @package _global_
# Encode and decode the test split with a trained autoencoder; one result file per model
# (out/XXXX_ID.h5: out_vec, gt_vec unpadded, attribute id), the release's layout.
#   python -m deepcad_lit task=reconstruct ckpt=PATH [data=...] [out=DIR]
task_name: reconstruct
entry: deepcad_lit.tasks.reconstruct.run
ckpt: ???
out: null           # null: <run dir>/predictions
device: cpu
overwrite: false    # false: models whose file exists are skipped (resume)
progress: true
