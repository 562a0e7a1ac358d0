# @package _global_
# Encode and decode the test split with a trained autoencoder; one result file per model
# (out/XXXX_ID.h5: out_vec = the decoder's raw rows, all 60; gt_vec unpadded; attributes id,
# out_rows, decode), the release's layout.
#   python -m deepcad_lit task=reconstruct ckpt=PATH [data=...] [out=DIR]
#   python -m deepcad_lit task=reconstruct ckpt=PATH decode.mode=valid [decode.candidates=8]
task_name: reconstruct
entry: deepcad_lit.tasks.reconstruct.run
ckpt: ???
out: null           # null: <run dir>/predictions
split: test         # test (the tables') | validation (what select=cd of task=train scores)
device: cpu
overwrite: false    # false: models whose file exists (same decode) are skipped (resume)
progress: true
code: true          # out/XXXX_ID.py beside each result whose rows build a solid (by protocol):
                    # the build123d script that rebuilds it
decode:
  mode: argmax      # argmax (the paper's) | valid: the argmax, then the next most probable
                    # vectors, built in turn; the first whose solid can be made is kept
  candidates: 8     # candidates per model for mode=valid, the argmax first
# mode=valid only: the protocol that judges a solid (release: the rows cut at the ground
# truth's length, by the release's segment rules | strict: the prediction up to its own
# EOS) and the build settings (the evaluation's, so their cloud cache serves both)
protocol: release
n_points: 2000
workers: null       # processes; null: all cores
timeout: 30         # seconds per candidate (build + sample)
cache_dir: ${paths.cache_dir}/clouds
