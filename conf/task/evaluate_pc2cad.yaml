# @package _global_
# Point cloud to CAD on the test split, in the layout of the supplement's Table 6: ACC_cmd,
# ACC_param, median CD x 10^3, invalid ratio, clean and noisy, the autoencoder's own
# reconstruction of the same ids beside them, the paper's rows under them.
#   python -m deepcad_lit task=evaluate_pc2cad ckpt=PATH [data=...] [noise=[0.0,0.02]]
defaults:
  - /fit@fit: default    # decode=fit: its candidates (conf/fit/default.yaml)
task_name: evaluate_pc2cad
entry: deepcad_lit.tasks.evaluate_pc2cad.run
ckpt: ???           # a checkpoint of task=train_pc2cad
ae_ckpt: null       # the autoencoder, if it is no longer where the checkpoint says
noise: [0.0, 0.02]  # one row per input setting: 0 = Ours, 0.02 = Ours-noise (along the normal)
ae_reference: true  # also score the autoencoder's own reconstruction of the same ids
placed: true        # also each row's solid as task=pc2cad writes it: its rows read by `protocol`
                    # (no cut at the ground truth's length), placed on the input cloud's box,
                    # its CD to the same ground truth (rows "... (placed on the input, ...)")
train_fit: true     # also the encoder on its own training clouds: latent MSE, ACC of argmax
                    # and rules (no kernel), beside the test rows (metrics.json train_fit)
decode: [argmax, rules, fit]  # a set of rows each: argmax (the paper's, the rows "Ours") |
                    # rules (ours, rows "... (rules decode)": the most probable vector whose
                    # commands pass the release's rules, lit/decoding.py decode_rules) | fit
                    # (ours, rows "... (fit decode)": candidates built and checked against the
                    # input cloud, the nearest kept; fit.*: conf/fit/default.yaml)
index: null         # decode=fit's retrieval index; null: beside ckpt (made from the training
                    # split where missing)
device: cpu
batch_size: 64
gt_json: null       # unquantised JSON tree; null: the data config's source
n_points: 2000      # points per surface for the Chamfer distance
eta: 3
workers: null       # processes; null: all cores
timeout: 30
cache_dir: ${paths.cache_dir}/clouds
progress: true
points:             # the input clouds: the data's point-cloud cache (as task=train_pc2cad)
  source: json
  n: 2048
  seed: 0
  noise: 0.0        # replaced by each setting of `noise`
  frame: null       # null: the checkpoint's (what it was trained on); bbox | dataset
  rotate: 0.0
  scale: 0.0
  cache: null
  json_root: null
  workers: null
  timeout: 60
  progress: true
