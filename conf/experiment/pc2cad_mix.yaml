# @package _global_
# The small-data recipe (pc2cad_small_data) with procedural models mixed into the training
# clouds (points.mix, deepcad_lit.data.mix): each epoch the 1,266 real
# training clouds of cad_json/0001 once and as many models of a pool of 8,192 procedural ones
# (share 0.5), shuffled together, their clouds sampled from their solids and put through the
# same subset, noise and frame as the real ones, their target the frozen autoencoder's z of
# their vector. The pool (data/procedural/stream/seed0-checked/) is made on first use before
# the budget (up to ~7 minutes on 2 cores, ~1.6 GB of clouds at 8,192 points), then reused.
# Validation and test stay the real splits. Measured at 30 minutes, 3 seeds, beside
# pc2cad_small_data (benchmarks/results/pc2cad/box_frame_mix_30min.json, docs/results.md): no
# gain beyond the seeds' spread. Not measured: points.mix.share=0.25, points.mix.pool=32768.
#   python -m deepcad_lit task=train_pc2cad +experiment=pc2cad_mix ae_ckpt=AE data=shared0001 budget=30
defaults:
  - pc2cad_small_data
  - _self_

points:
  mix:
    share: 0.5
