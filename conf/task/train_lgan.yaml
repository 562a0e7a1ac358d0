# @package _global_
# Train the latent GAN on the frozen autoencoder's train latents (task=encode's cache,
# computed first if missing). The checkpoint records the autoencoder (path + sha256).
#   python -m deepcad_lit task=train_lgan ae_ckpt=AE.ckpt [data=...] [budget=MINUTES]
#   python -m deepcad_lit task=train_lgan ae_ckpt=AE.ckpt latents=train+pool latents_pool=16384
defaults:
  - override /model: latent_gan
task_name: train_lgan
entry: deepcad_lit.tasks.train_lgan.run
ae_ckpt: ???
ckpt_path: null            # resume from this GAN checkpoint
split: train
# The latents it learns from (deepcad_lit/tasks/train_lgan.py: why, the cost, novelty):
# train: the split's (the paper's); train+pool: those plus the first latents_pool models of
# the procedural pool the data's training loop reads (data=procedural: data.stream's; real
# data: data.mix's, procedural models beside the real ones), less its validation and test
# vectors, as the stream leaves them out; pool: the pool's alone. The pool's latents are
# encoded once (an estimate: ~5-10 s for 16,384 on the main job's network, ~30 s on the
# release's, 2 cores) into <ckpt stem>.latents.pool<N>.h5 beside the checkpoint, before the
# fit (outside the budget), and only read after. Data without a pool is refused. Novelty
# (task=evaluate_gen) stays against the training split: a copy of a pool model counts as
# novel there.
latents: train             # train | pool | train+pool
latents_pool: 16384        # pool models (with pool); a quarter of data=procedural's 65,536
lgan_batch_size: 256
device: cpu                # of the encoding
model:
  generator:
    d_z: null              # null: the autoencoder's d_z
trainer:
  max_epochs: 100000000    # the schedule is model.iterations (or the budget)
  gradient_clip_val: null  # manual optimisation clips nothing
  log_every_n_steps: 50
callbacks:
  model_checkpoint:
    monitor: null
    filename: "lgan_{step:07d}"
    save_top_k: 1
    every_n_epochs: null
    every_n_train_steps: 6000   # global steps: 5 critic + 1 generator per iteration
  last_checkpoint:
    every_n_epochs: null
    every_n_train_steps: 6000
  learning_rate_monitor: null
  time_budget:
    shape_lr: false        # WGAN-gp trains at a constant rate; the budget only bounds it
