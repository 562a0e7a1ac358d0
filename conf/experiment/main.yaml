# @package _global_
# The main job's autoencoder recipe: what `python -m deepcad_lit` trains its autoencoder with.
# conf/task/main.yaml reads this file (its defaults list), so a change here changes the main
# job; +experiment=main gives any other task the same recipe, e.g. the main job's
# autoencoder stage (budget 9 x shares.autoencoder 0.6 = 5.4 minutes) measured over seeds:
#   benchmarks/equal_budget.py --minutes 5.4 --data procedural --seeds 8 +experiment=main
# (tests/test_experiment_main.py checks that the two configs train the same way).
# Table 2's six methods (ours_aug, ours, ablation_arcmid, ablation_trans, ablation_rel,
# ablation_regr) compose this file too and change only their own keys (representation,
# augmentation; Alt-Regr also turns the two ordinal levers off: it has no levels), so they
# train on this network with this schedule; ours_paper is Ours on the paper's network.
# The network is the release's architecture (conf/model/autoencoder_release.yaml: pre-norm
# blocks) sized to the budget: 128 wide, 2 + 2 blocks, feed-forward 256 (1.3M parameters
# where the release's 256/4/512 has 5.9M), no dropout, ordinal targets and an ordinal start
# for the level embedding; Adam 2e-3. The size, over 3 seeds at the main job's budget (the
# lever table of docs/levers.md, AMD EPYC, benchmarks/results/ae/main_stage_size_*.json;
# ACC_param min / median):
# 128/2/256 2,472-2,702 steps, 79.10 / 80.63 %; 256/2/512 1,137-1,251 steps, 72.79 / 72.84;
# 256/4/512 523-557 steps, 65.13 / 65.15. The screening path (docs/levers.md, Intel Xeon, one seed
# a row): the release's own size made 278
# steps, ACC_cmd / ACC_param 88.65 / 63.28 %, median CD 217.8e-3; 2 + 2 blocks 716 steps
# (90.65 / 64.82); 128/2/256 2,210 steps (92.06 / 68.56, its training models 80.85: it
# memorises the fixed split); with the stream (data/procedural.yaml) 2,571 steps (94.55 /
# 70.62); with the ordinal targets and start 94.24 / 71.39, median CD 66.1e-3; without
# dropout 3,943 steps, 96.36 / 80.98, median CD 6.7e-3, 64% of the test models within CD
# 20e-3; with Adam 2e-3 in place of 1e-3, 3,685 steps, 97.14 / 83.09, 3.6e-3, 68%, 6%
# invalid. Dropout costs a CPU step time (its masks) and, with a stream that is never
# memorised, buys nothing. On small real data (cad_json/0001, 1,266 training models) the
# recipe alone memorises them within a minute (4 minutes, 3 seeds, AMD EPYC: ACC_cmd / ACC_param
# 91.17 / 80.16 % medians, 18.8% invalid); add data.augment=true data.mix.share=0.5 (the
# paper's augmentation and procedural models mixed in, docs/levers.md's real-data table:
# 96.16 / 85.02 %, 7.2% invalid; the mix alone 96.29 / 85.30 %, 5.8%), and at 30
# minutes over 3 seeds the figures of benchmarks/results/ae/real30_aug_mix.json). The paper's
# post-norm network under a 5% warm-up can sit on a plateau (docs/levers.md's warm-up table), the
# pre-norm one does not.
defaults:
  - override /model: autoencoder_release

model:
  optimizer:
    lr: 2.0e-3           # the release: 1e-3 (one seed here: 83.09 against 80.98 ACC_param)
  ordinal_sigma: 1.0     # Gaussian targets over the neighbouring levels (models/loss.py)
  net:
    d_model: 128
    n_layers_enc: 2
    n_layers_dec: 2
    dim_ff: 256
    d_z: 256             # the latent GAN's (conf/model/latent_gan.yaml)
    dropout: 0.0
    attn_dropout: 0.0
    arg_embed_init: ordinal   # neighbouring levels start close (models/embedding.py)

data:
  representation: ours
  augment: false
  batch_size: 64         # more steps in a short budget than the paper's 512
trainer:
  precision: 32-true     # not auto: fp32 is what every CPU runs; at this size bf16 gains
                         # little where it exists (a step with dropout 111 against 137 ms on a
                         # Xeon with AMX), not measured across seeds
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
