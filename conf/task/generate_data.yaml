# @package _global_
# The built-in procedural data set: n seeded sketch-extrude models (DeepCAD JSON + release
# vectors + a 90/5/5 split), checked by building each solid; resumable, parallel.
#   python -m deepcad_lit task=generate_data n=2000 out=data/procedural seed=0
task_name: generate_data
entry: deepcad_lit.tasks.generate_data.run
n: 2000                                # models
out: ${paths.data_dir}/procedural      # gets cad_json/, cad_vec/, train_val_test_split.json
seed: 0                                # the data set's seed: model i comes from (seed, i)
workers: null                          # processes; null: all cores; 0 or 1: this process
compare: true                          # print the histograms beside ../shared/data cad_json/0001's
reference_max_files: null              # subsample the real files for that (null: all 1,616)
