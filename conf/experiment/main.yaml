# @package _global_
# The main job's autoencoder recipe: what `python -m deepcad_lit` trains its autoencoder with.
# conf/task/main.yaml reads this file (its defaults list), so a change here changes the main
# job; +experiment=main gives any other task the same recipe, e.g. the main job's
# autoencoder stage (budget 9 x shares.autoencoder 0.6 = 5.4 minutes) measured over seeds:
#   benchmarks/equal_budget.py --minutes 5.4 --data procedural --seeds 8 +experiment=main
# (tests/test_experiment_main.py checks that the two configs train the same way).
# The network is the release's (conf/model/autoencoder_release.yaml: pre-norm blocks), Adam
# 1e-3. Measured over 4 seeds each, two one-thread runs side by side (issue 17's lever table
# in the README): the paper's post-norm network under this 5% warm-up sat on a plateau of
# val loss ~6.3 (one seed of four never left it; ACC_cmd min / median 72.7 / 73.9 %); the
# pre-norm network left it by step 144-173 in every seed (83.0 / 83.6 %). A warm-up of 200
# steps also ends the post-norm plateau (81.4 / 83.3 %) but costs the pre-norm network
# (75.2 / 77.6 %), so the warm-up stays 5% of the budget.
defaults:
  - override /model: autoencoder_release

data:
  representation: ours
  augment: false
  batch_size: 64         # more steps in a short budget than the paper's 512
trainer:
  precision: 32-true     # not auto: the one bf16-mixed run that stalled (at val loss 6.4)
                         # was of the former post-norm network; bf16 with the release's
                         # network is not yet measured across seeds (no bf16 CPU was at hand)
  gradient_clip_val: 1.0
  check_val_every_n_epoch: 1   # validation after every epoch (~29 steps at batch 64 on the
                               # procedural data: fine enough for the plateau's end)
# With a budget, the learning rate follows the budget, not model.scheduler: the model's own
# scheduler is dropped (tasks/main.py autoencoder_stage_cfg) and callbacks.time_budget warms
# up linearly over `warmup` of the budget, then decays (cosine) to `final` x the base rate.
# Without a budget (budget=null) the model's own schedule runs.
schedule_to_budget: true
callbacks:
  time_budget:
    warmup: 0.05
    final: 0.05
    shape_lr: true
