# @package _global_
# Train the point-cloud encoder (PointNet++) to regress a trained autoencoder's z, on the
# point clouds of the data's models (sampled once into a cache beside the vectors), then test
# its best checkpoint (val/mse).
#   python -m deepcad_lit task=train_pc2cad ae_ckpt=PATH [data=...] [epochs=200] [points.noise=0.02]
# The module's config is `encoder` (conf/model/pc2cad.yaml, placed there: a task cannot
# override the model group, which comes after it in the root defaults), e.g. encoder.net.k=16.
# batch_size, epochs and monitor are the task's for the same reason (the data, trainer and
# callbacks groups would override them): they set data.batch_size, trainer.max_epochs and the
# checkpoint's monitor.
defaults:
  - /model@encoder: pc2cad
  - _self_

task_name: train_pc2cad
entry: deepcad_lit.tasks.train_pc2cad.run
ae_ckpt: ???        # the autoencoder checkpoint (task=train) whose z is regressed
ckpt_path: null     # resume from this checkpoint
test: true          # score the best checkpoint on the test split afterwards
batch_size: 128     # the supplement's
epochs: 200         # the supplement's full schedule (+trainer.max_time=... bounds the wall clock)
monitor: val/mse    # what the checkpoint callback keeps the best of (min)
monitor_mode: min
points:             # the data's point clouds (deepcad_lit.data.datamodule, points=...)
  source: json      # json: the unquantised JSON shape | vec: the quantised vector's
  n: 2048
  seed: 0
  noise: 0.0        # 0.02: the supplement's noisy setting (along the normal, every split)
  rotate: 0.0       # train augmentation: max degrees about a random axis (off; z encodes
                    # the model's orientation, so a rotated cloud has another target)
  scale: 0.0        # train augmentation: scale in [1 - s, 1 + s] (off)
  anisotropic: 0.0  # train augmentation: a scale of its own per axis in [1 - a, 1 + a] (off)
  jitter: 0.0       # train augmentation: Gaussian noise of this sigma per coordinate (off)
  noise_up_to: 0.0  # train augmentation: noise along the normal, amplitude U[0, a] a cloud
  subsample: null   # draw this many of the n cached points (n=8192 subsample=2048: a
                    # new 2,048 of a dense pool every epoch; val / test: one fixed draw)
  # scan-like corruptions, train split only (deepcad_lit.data.corrupt): each a probability
  # a cloud gets it (0: off) and its magnitude; the count is kept (refilled from what is left)
  density: 0.0              # uneven density: thinned by a smooth random field ...
  density_contrast: 10.0    # ... the densest region this many times the sparsest's density
  missing_side: 0.0         # a missing side: points facing away from a random view removed,
  missing_side_angle: 90.0  # those whose normal is within this many degrees of away (90: all)
  hole: 0.0                 # a hole: points within a ball at a random point removed, of
  hole_radius: 0.3          # this radius (a share of the cloud's largest half-extent)
  misalign: 0.0             # misalignment: a rotation by up to misalign_degrees (before the
  misalign_degrees: 3.0     # frame: a turned scan framed as task=pc2cad frames it), a scale in
  misalign_scale: 0.02      # [1 - s, 1 + s] and a shift up to misalign_shift per axis (after
  misalign_shift: 0.02      # the frame, which would undo them; frame units: half-extent 0.75)
  frame: bbox       # the clouds' frame, every split (deepcad_lit.cad.frame): bbox = each
                    # cloud's box centred, largest half-extent 0.75, as task=pc2cad frames a
                    # scan | dataset = the DeepCAD normalised frame (older checkpoints'); the
                    # checkpoint records it, and task=pc2cad / evaluate_pc2cad follow it
  cache: null       # null: <data.root>/points_<source>_<n>.h5
  json_root: null   # null: data.convert_from, else <data.root>/cad_json
  workers: null     # sampling processes; null: all cores
  timeout: 60
  progress: true
  # procedural models mixed into the training clouds (deepcad_lit.data.mix, "Point clouds"):
  # each epoch every real training cloud once plus share / (1 - share) as many pool models,
  # shuffled together; their clouds sampled from their solids (points.n points, through
  # every training-split option above) and their target the frozen autoencoder's z of their
  # vector. The pool is made on first use, before the budget's clock (a solid and a sampling
  # a model: 8,192 take up to ~7 minutes on 2 cores) and only read after; a model whose solid
  # fails is left out and counted. Validation and test stay the real splits.
  mix:
    share: null     # 0 < share < 1: the procedural share of an epoch's clouds; null: off
    pool: 8192      # models in the pool (their clouds: 8,192 x points.n x 24 bytes on disk)
    seed: 0         # the pool's own seed, not the training seed
    checked: true   # drawn as data=procedural's models (solid checked, its box normalises)
    root: ${paths.data_dir}/procedural   # the pool lives in root/stream/seed<seed>-checked/
    folder: null    # null: under root, as above; else the pool's own folder
    cache: null     # the pool's clouds; null: <pool folder>/points_vec_<points.n>.h5
