# @package _global_
# Train the autoencoder (and test its best checkpoint).
#   python -m deepcad_lit task=train [data=...] [model=...] [+experiment=NAME]
#   python -m deepcad_lit task=train ckpt_path=last     # resume the newest run of this task
task_name: train
entry: deepcad_lit.tasks.train.run
# Resume from: PATH (a .ckpt); last (this run folder's checkpoints/last.ckpt, else the newest
# last.ckpt under ${paths.log_dir}/<task_name>/runs/); null: a fresh run, unless this run
# folder (the same hydra.run.dir) has a checkpoints/last.ckpt already.
ckpt_path: null
test: true          # score the best checkpoint on the test split afterwards
