# The built-in default: procedural CAD models made by the project itself
# (deepcad_lit.data.procedural.generate_dataset) into ${paths.data_dir}/procedural on first
# use (DataModule.prepare_data, when its split file is absent), then packed into vectors.h5.
defaults:
  - deepcad
  - _self_

root: ${paths.data_dir}/procedural
generate:
  n: 2000            # ~20 ms of a core a model (each checked by building its solid): ~20 s
                     # for 2,000 on 2 cores (benchmarks/first_use.py)
  seed: 0            # the data set's own seed, not the training seed
  workers: null      # all cores
batch_size: 512
num_workers: 0
# The training split is a stream: the training loop reads models of a pool far larger than
# one budget sees (the main job's 5.4 minutes read ~250k samples; the fixed split would cycle
# its 1,800 models ~140 times and be memorised), made on first use into root/stream/ (vectors
# only: 65,536 in ~1.5 minutes on 2 cores, benchmarks/first_use.py; outside the budget) and
# kept for later runs; each epoch is as long as the training split, the training seed decides
# its models; validation and test stay the fixed splits. Measured (docs/levers.md, the main job's
# stage, one seed each, Intel Xeon): the 128-wide network made 2,210 steps on the fixed split,
# ACC_cmd / ACC_param 92.06 / 68.56 % with 80.85 % on its training models (memorised), and
# 2,571 steps on the stream, 94.55 / 70.62 % (invalid 18 -> 12 %).
# data.stream.enabled=false trains on the fixed split (deepcad_lit/data/stream.py: why a
# pool, the measured figures, what each key does).
stream:
  enabled: true
  pool: null         # models in the pool; null: 32x generate.n rounded up to a power of two
                     # (65,536 for the 2,000 models here)
  seed: 0            # the pool's own seed (a seed space apart from the data set's models)
  checked: false     # true: each model's solid built and checked, as the data set's (2.6x
                     # the cost); vectors only differ in 2.3% of models' extrusion rows
  epoch_size: null   # null: the training split's size
  workers: null      # all cores
  folder: null       # null: root/stream/seed<seed>-<checked|vectors>
