# @package _global_
# Ours (paper Table 2): the release's 60x17 vector, quantised parameters, no augmentation.
# Trained with the main job's recipe (main.yaml, the defaults below: the release's pre-norm
# network at 128 / 2 + 2 / 256, d_z 256, no dropout, ordinal targets and start, Adam 2e-3,
# batch 64, clipping 1.0, validation every epoch, the learning rate shaped to the budget), as
# are the other five methods of Table 2: each changes only its own keys (its representation,
# augmentation, method and tags). ours_paper.yaml is Ours on the paper's network.
#   python -m deepcad_lit task=equal_budget +experiment=ours budget=10 data=shared0001
#   python -m deepcad_lit +experiment=ours [data=deepcad data.root=...]    # no budget
defaults:
  - main
  - _self_

method: Ours
tags: [autoencoder, ours]

data:
  representation: ours
  augment: false
# No budget by default: the model's own schedule (a 2,000-step warm-up, then flat) for
# trainer.max_epochs (the paper's 1000). budget=MINUTES bounds the run, and under
# task=equal_budget or the main job the learning rate then follows the budget
# (main.yaml's schedule_to_budget; task=train keeps the model's: add model.scheduler=null).
budget: null
