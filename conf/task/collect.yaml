# @package _global_
# One table (Markdown + CSV) of a sweep's runs in the layout of the paper's Table 2, a row a run,
# and table_seeds.md: a row a method, the median (min-max) over its runs (seeds).
#   python -m deepcad_lit task=collect runs=logs/train/multiruns/<date> [out=DIR]
task_name: collect
entry: deepcad_lit.tasks.collect.run
runs: ???           # the folder of the runs (each with its metrics.json)
out: null           # null: write table.md, table.csv and table_seeds.md into runs
