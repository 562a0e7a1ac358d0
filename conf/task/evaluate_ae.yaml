# @package _global_
# The autoencoder's Table 2 line: ACC_cmd, ACC_param, CD (median/mean/trimmed, x 10^3),
# invalid ratio; per_model.csv, metrics.json and table.md in the run dir.
#   python -m deepcad_lit task=evaluate_ae predictions=DIR [gt_json=DIR] [method=Ours]
#   python -m deepcad_lit task=evaluate_ae ckpt=PATH [data=...]   (reconstructs first)
#   python -m deepcad_lit task=evaluate_ae ckpt=PATH split=validation  (the validation split)
#   python -m deepcad_lit task=evaluate_ae ckpt=PATH data=fusion360  (Table 4: the cross-dataset
#     test, the paper's line printed beside ours)
#   python -m deepcad_lit task=evaluate_ae ckpt=PATH decode.mode=valid  (the validity-aware
#     decode, labelled; not the paper's)
task_name: evaluate_ae
entry: deepcad_lit.tasks.evaluate_ae.run
predictions: null   # folder of result files (out_vec, gt_vec); null: reconstruct with ckpt
ckpt: null          # an autoencoder checkpoint (used when predictions is null)
out: null           # where reconstruct writes (null: <run dir>/predictions)
split: test         # the split reconstructed (with ckpt): test (the tables') | validation
                    # (what select=cd of task=train scores its checkpoints on)
device: cpu         # of the reconstruction
overwrite: false
method: Ours        # the table line's name
paper_row: null     # the paper's line printed beside ours; null: by the data config
                    # (data=fusion360: Table 4), none for other data
protocol: release   # the headline: release (its test.py: the prediction cut at the ground
                    # truth's length, sketch rows after the last Ext ignored) | strict (the
                    # prediction up to its own EOS, a dangling sketch invalid)
protocols_beside: [strict]   # scored and printed beside it, each line labelled; [] for none
decode:             # of the reconstruction (with ckpt); see conf/task/reconstruct.yaml
  mode: argmax      # argmax (the paper's) | valid (the first of the candidates that builds)
  candidates: 8     # candidates per model for mode=valid, the argmax first
gt_json: null       # unquantised JSON tree (XXXX/ID.json or flat); null: the data config's source
gt_points: auto     # auto: JSON where found, else gt_vec | json: JSON only | vec: gt_vec only
n_points: 2000      # points per surface
eta: 3              # ACC_param tolerance in levels
trim: 0.1           # trimmed mean: this share cut from each end (scipy.stats.trim_mean)
workers: null       # processes; null: all cores
timeout: 30         # seconds per model (build + sample); past it the model is invalid
cache_dir: ${paths.cache_dir}/clouds   # sampled clouds kept between runs; null: none
progress: true
