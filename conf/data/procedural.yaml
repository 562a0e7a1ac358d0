# The built-in default: procedural CAD models made by the project itself
# (deepcad_lit.data.procedural.generate_dataset) into ${paths.data_dir}/procedural on first
# use (DataModule.prepare_data, when its split file is absent), then packed into vectors.h5.
defaults:
  - deepcad
  - _self_

root: ${paths.data_dir}/procedural
generate:
  n: 2000            # ~0.1 s of CPU a model (each is checked by building its solid)
  seed: 0            # the data set's own seed, not the training seed
  workers: null      # all cores
batch_size: 512
num_workers: 0
