# The real DeepCAD JSON of ../shared/data (folder 0001: 1,616 models, 1,409 within the
# limits), converted on first use (DataModule.prepare_data -> task=convert's engine, resumable)
# into ${paths.cache_dir}/shared0001, split by the release's own split file (1,266 / 62 / 69
# of its ids survive). For tests and benchmarks on real data; not shipped.
defaults:
  - deepcad
  - _self_

root: ${paths.cache_dir}/shared0001
split_file: ${paths.shared_dir}/deepcad/train_val_test_split.json
convert_from: ${paths.shared_dir}/deepcad/cad_json/0001
batch_size: 512
num_workers: 0
