# @package _global_
# Train the autoencoder (the default job).
task_name: train
entry: deepcad_lit.tasks.train.run
ckpt_path: null     # resume from this checkpoint
test: true          # score the best checkpoint on the test split afterwards
