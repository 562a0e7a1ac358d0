# The DeepCAD data: the release's download as it is (data.root=.../data with its cad_vec/ and
# train_val_test_split.json), or a task=convert output folder (its vectors.h5 is used when
# present). Ids of the split missing from the store are dropped, with a logged count.
_target_: deepcad_lit.data.datamodule.CADDataModule
root: ${paths.data_dir}/deepcad
store: null              # null: root/vectors.h5 if present, else root/cad_vec
split_file: null         # null: root/train_val_test_split.json
batch_size: 512
num_workers: 4
representation: ours     # ours | rel | trans | arcmid | regr
augment: false           # Ours+Aug (train split only)
augment_p: 0.5
seed: ${seed}
max_train: null
max_val: null
max_test: null
ids: null                # keep only these ids (a list or a file of them)
split_override: null     # {train: [...], validation: [...], test: [...]} or a split file
convert_from: null
generate: null
pin_memory: false
drop_last: false
