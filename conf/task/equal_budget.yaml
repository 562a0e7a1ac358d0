# @package _global_
# Train the autoencoder for `budget` minutes, then score its best checkpoint as the tables do
# (task=evaluate_ae: the release's protocol, strict beside) and its ACC on training models.
#   python -m deepcad_lit task=equal_budget budget=30 data=shared0001 [+experiment=...]
#   (benchmarks/equal_budget.py prints the rows and one JSON line)
task_name: equal_budget
entry: deepcad_lit.tasks.equal_budget.run
budget: 30              # minutes of training (validation included)
n_train_scored: 256     # training models scored for the train-test gap (0: none)
eval_workers: null      # processes of the evaluation (null: all cores)
ckpt_path: null
test: true
