# @package _global_
# The small-data recipe (pc2cad_small_data) with every scan-like corruption of the training
# clouds on (deepcad_lit.data.corrupt): each training cloud, independently,
# - thinned by a smooth random density field (densest region 10x the sparsest), p 0.3;
# - its side facing away from a random view removed (a single-view scan), p 0.2;
# - a hole: the points within a ball at a random point removed (0.3 of its half-extent), p 0.2;
# - misaligned: turned by up to 3 degrees before the frame, scaled by up to 2% and shifted by
#   up to 0.02 per axis after it, p 0.5;
# the count kept (2,048, refilled from what is left of the 8,192-point pool). Validation and
# test clouds stay clean. Measured together at 10 minutes, 3 seeds (benchmarks/pc2cad_budget.py,
# benchmarks/results/pc2cad/levers_10min.json): clean ACC_cmd 71.77, noisy 71.28 against the
# recipe's 71.65 / 69.88 -- they cost nothing on the test clouds. Not measured: each on its own
# (points.density=0.3, points.missing_side=0.2, points.hole=0.2, points.misalign=0.5; the
# magnitudes are the task's defaults).
#   python -m deepcad_lit task=train_pc2cad +experiment=pc2cad_scanlike ae_ckpt=AE data=shared0001 budget=30
defaults:
  - pc2cad_small_data
  - _self_

points:
  density: 0.3
  missing_side: 0.2
  hole: 0.2
  misalign: 0.5
