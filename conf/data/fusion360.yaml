# The Fusion 360 Gallery reconstruction files of ../shared/data/fusion360 (Willis et al. 2021):
# the paper's cross-dataset test (Table 4), an autoencoder trained on DeepCAD scored on them.
#   python -m deepcad_lit task=evaluate_ae data=fusion360 ckpt=AE.ckpt
# Converted on first use (DataModule.prepare_data -> task=convert's engine, which reads each
# file with the reader its content asks for) into ${paths.cache_dir}/fusion360; every file that
# converts is in the test split (the engine lists them in ids.txt); nothing to train on.
# The full gallery: data.convert_from=DIR (its reconstruction/*.json) data.root=A_NEW_CACHE.
defaults:
  - deepcad
  - _self_

root: ${paths.cache_dir}/fusion360
convert_from: ${paths.shared_dir}/fusion360
split_override:
  train: []
  validation: []
  test: ${data.root}/ids.txt
batch_size: 64
num_workers: 0
