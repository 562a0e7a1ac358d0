# @package _global_
# The main job (python -m deepcad_lit): the autoencoder trained within the budget, scored
# on the test split, reconstructions as STEP with a gallery, a short latent GAN run and
# generated models, training curves, metrics.json and report.md in the run folder.
#   python -m deepcad_lit [budget=MINUTES] [data=deepcad data.root=DIR] [+experiment=NAME]
# The autoencoder's recipe (batch, precision, schedule) is conf/experiment/main.yaml, read
# here; an experiment on the command line (+experiment=NAME) comes after it.
defaults:
  - /experiment/main
  - _self_

task_name: main
entry: deepcad_lit.tasks.main.run
budget: 9              # minutes for the stages, split by `shares` (the job ends within ~10);
                       # null: each stage's own schedule (the paper's 1000 epochs; 200,000
                       # GAN iterations)
shares:
  autoencoder: 0.6     # the rest: data on first use, evaluation, pictures, generation
  gan: 0.15
ckpt_path: null        # resume the autoencoder from this checkpoint (or `last`)
test: true
n_reconstruct: 16      # test models written as STEP and shown beside their ground truth
gan: true              # the latent GAN stage
gan_latents: null      # the latents it learns from: null: task=train_lgan's (train, the
                       # split's); train+pool / pool: also / only the stream's pool's
gan_latents_pool: null # with pool: how many pool models; null: task=train_lgan's (16,384)
gan_batch_size: 64     # the GAN stage's batch within a budget; null, or budget=null: task=
                       # train_lgan's (256, the paper's). At the stage's 1.35 minutes batch 64
                       # builds 53.5-54.5% against 45-46% (3 seeds a row, twice: docs/levers.md)
gan_validity_weight: 1.0   # the generator's decoded-validity term (model=latent_gan's
                       # validity_weight; 0 or null: the model's 0, the paper's GAN). At the
                       # stage's 1.35 minutes on cad_json/0001 weight 1 builds 93.0% (89.0-
                       # 96.5) against 55.0% without it at the same COV (3 seeds a row:
                       # docs/results.md, gan/validity_term_real_81s.json); budget=null
                       # keeps it (not measured)
n_generate: 16
truncation: null       # of the generated models' GAN noise: null: N(0, 1), the paper's; TAU
                       # (> 0): truncated to [-TAU, TAU], named in the report (task=generate's)
workers: null          # solid-building processes; null: all cores
cache_dir: ${paths.cache_dir}/clouds
progress: true
