# @package _global_
# Train the autoencoder for `budget` minutes, then score its best checkpoint as the tables do
# (task=evaluate_ae: the release's protocol, strict beside) and its ACC on training models.
#   python -m deepcad_lit task=equal_budget budget=30 data=shared0001 [+experiment=...]
#   python -m deepcad_lit task=equal_budget budget=5.4 data=procedural +experiment=main
#     (the main job's autoencoder stage, its recipe conf/experiment/main.yaml)
#   (benchmarks/equal_budget.py prints the rows and one JSON line)
# Its default recipe is the main job's (conf/experiment/main.yaml, read here: batch 64, fp32,
# the release's network, the learning rate shaped to the budget); an experiment on the command
# line (+experiment=NAME) comes after it.
defaults:
  - /experiment/main
  - _self_

task_name: equal_budget
entry: deepcad_lit.tasks.equal_budget.run
budget: 30              # minutes of training (validation included)
n_train_scored: 256     # training models scored for the train-test gap (0: none)
eval_workers: null      # processes of the evaluation (null: all cores)
# threads: the root config's (auto: the cores free at start, what the main job uses;
# benchmarks/equal_budget.py --side-by-side: 1)
plateau:                # where val/loss left its early plateau (equal_budget.json):
  reference_step: 50    # the first validation at or after this step is the reference;
  drop: 0.1             # the plateau ends at the first one this share below it
ckpt_path: null
test: true
# the checkpoint trained, tested and scored: acc_param (the checkpoint callback's monitor) |
# cd (its select_top_k best scored on select_n validation models after the fit, the lowest
# median CD over all kept); conf/task/train.yaml says how and what it costs
select: acc_param
select_top_k: 5
select_n: 100
