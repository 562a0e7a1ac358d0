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
# Procedural models mixed into the real training split (off: share null), a lever for small
# real data: data=shared0001 data.mix.share=0.5 trains each epoch on the 1,266 real models
# plus 1,266 models of the generator's pool, shuffled together; validation and test stay the
# real splits (the pool's vectors that equal one of theirs are left out). The pool is
# data=procedural's stream pool, made on first use where absent (vectors only, ~2 minutes on
# 2 cores) and only read after. The training seed decides which pool models and the order
# (deepcad_lit/data/mix.py: why, what an epoch is, the same frame and format).
mix:
  share: null        # 0 < share < 1: the procedural share of an epoch's samples (0.5: as
                     # many procedural models as real ones); null: the real split alone
  pool: 65536        # models in the pool (data=procedural's: 32 x its 2,000)
  seed: 0            # the pool's own seed (0: data=procedural's pool), not the training seed
  checked: false     # true: each pool model's solid built and checked (2.6x the cost)
  root: ${paths.data_dir}/procedural   # the procedural data's root; the pool lives in its
                                       # stream/seed<seed>-<checked|vectors>/
  folder: null       # null: under root, as above; else the pool's own folder
  workers: null      # processes that make an absent pool; null: all cores
