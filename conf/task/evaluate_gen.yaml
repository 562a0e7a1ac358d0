# @package _global_
# COV, MMD, JSD of generated shapes against the test set (the paper's Table 3, its units:
# COV in %, MMD and JSD x 10^2); metrics.json and table.md in the run dir.
#   python -m deepcad_lit task=evaluate_gen generated=DIR [reference=DATA_ROOT] [method=DeepCAD]
#   python -m deepcad_lit task=evaluate_gen ckpt=LGAN.ckpt baselines=true 'truncation=[null,1,0.5]'
task_name: evaluate_gen
entry: deepcad_lit.tasks.evaluate_gen.run
generated: null         # folder of h5 files, dataset out_vec or vec, one generated shape each
ckpt: null              # or a latent GAN checkpoint: draw n_pool shapes from it
ae_ckpt: null           # the autoencoder (null: the one the GAN names), for baseline (a)
n_pool: null            # shapes drawn for each set (null: n_generated x repeats)
truncation: null        # of the GAN's noise (ckpt=): null: N(0, 1), the paper's; TAU (> 0):
                        # the normal truncated to [-TAU, TAU] (each coordinate drawn again
                        # while |n| > TAU), not the paper's protocol; a list, e.g.
                        # [null,1.0,0.5]: one row each, "<method> (truncation TAU)", beside
                        # the same baselines
protocol: release       # release: generated shapes built by the release's rules (sketch rows
                        # after the last extrusion dropped), strict valid % beside it;
                        # strict: the decoded rows as they are
baselines: false        # also (a) uniform z decoded, (b) a random sample of training models
novelty: true           # novelty against the reference data's train split
reference: null         # data folder (split file + cad_vec/ or vectors.h5); null: data.root
reference_split: test
reference_split_file: null   # null: <reference>/train_val_test_split.json
reference_json: null    # unquantised JSON tree of the reference; null: the data config's source
reference_points: json  # json: from the JSON where found, else the vector | vec: the vectors
method: DeepCAD         # the table line's name
n_reference: 1000
n_generated: 3000
n_points: 2000
repeats: 3
jsd_resolution: 28      # JSD grid points per axis, at linspace(-1, 1, 28) (the release's)
device: cpu             # of the pairwise Chamfer distances (cuda: much faster)
chunk: 64              # clouds per tile of the pairwise Chamfer matrix
workers: null
timeout: 30
cache_dir: ${paths.cache_dir}/clouds
progress: true
