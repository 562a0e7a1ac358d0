# @package _global_
# The main job's autoencoder recipe: what `python -m deepcad_lit` trains its autoencoder with.
# conf/task/main.yaml reads this file (its defaults list), so a change here changes the main
# job; +experiment=main gives any other task the same recipe, e.g. the main job's
# autoencoder stage (budget 9 x shares.autoencoder 0.6 = 5.4 minutes) measured over seeds:
#   benchmarks/equal_budget.py --minutes 5.4 --data procedural --seeds 8 +experiment=main
# (tests/test_experiment_main.py checks that the two configs train the same way). The network
# and the optimizer are conf/model/autoencoder.yaml's, as in the main job.
defaults:
  - override /model: autoencoder

data:
  representation: ours
  augment: false
  batch_size: 64         # more steps in a short budget than the paper's 512
trainer:
  precision: 32-true     # not auto: one bf16-mixed run of the main job (its warm-up reaches
                         # lr 1e-3 in ~20 steps) stalled at val loss 6.4 from step 57 (ACC_cmd
                         # 38%), where fp32 runs learn; until that is understood the user's
                         # job trains in fp32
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
