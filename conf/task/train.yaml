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
# Which checkpoint is tested (and written as best_checkpoint in metrics.json; task=equal_budget
# scores it): acc_param, the checkpoint callback's best by its monitor (val/acc_param,
# conf/callbacks/model_checkpoint.yaml) | cd: that callback keeps its select_top_k best
# (save_top_k; last.ckpt and resuming as before), and after the fit (outside the time budget)
# each is scored on at most select_n validation models by task=evaluate_ae's code (decode,
# build, Chamfer distance by the release's protocol; <run dir>/select/<checkpoint>/), and the
# one with the lowest median CD over all of them (an invalid model as infinite), ties broken
# by the release's median CD, is kept; metrics.json names it (selected_by) and lists every
# candidate's figures (selection.candidates). A candidate that fails is logged and ranks last.
# Cost, an estimate (not measured at these sizes): K reconstructions and kernel builds of N
# models after the fit; the main job's test scoring (100 procedural models, both protocols)
# took 4.8 s on 2 cores, so K=5, N=100 is roughly 25 s on procedural data and a few times that
# on real models; the validation ground truths are built once (the cloud cache).
select: acc_param
select_top_k: 5     # select=cd: the checkpoints kept and scored
select_n: 100       # select=cd: validation models scored per checkpoint (a seeded subset,
                    # as data.max_val takes one); null: all
eval_workers: null  # select=cd: processes of the scoring (null: all cores; 0: in this one)
