# @package _global_
# A scan or mesh (.ply .xyz .npy .stl .obj), or a folder of them, to CAD: NAME.h5 (the CAD
# vector), NAME.step (in the input's frame), NAME.png (input points beside the solid) and
# report.json in out (default: the run dir).
#   python -m deepcad_lit task=pc2cad input=FILE_OR_FOLDER ckpt=PATH [out=DIR]
defaults:
  - /fit@fit: default    # decode=fit: its candidates (conf/fit/default.yaml)
task_name: pc2cad
entry: deepcad_lit.tasks.pc2cad.run
input: ???          # a file, or a folder of files
ckpt: ???           # a checkpoint of task=train_pc2cad (it records its autoencoder)
ae_ckpt: null       # the autoencoder, if it is no longer where the checkpoint says
out: null           # null: the run dir
normalize: bbox     # bbox: the box frame (deepcad_lit.cad.frame): the input's bounding box
                    # centred, largest half-extent -> 0.75, as the training clouds; the solid
                    # placed back on the input's box | none: the input as it is (already in
                    # the checkpoint's frame), the solid as decoded (DeepCAD frame)
n_points: 2048      # points read from each file (subsampled / topped up; meshes sampled)
seed: 0
protocol: release   # the solid's rows, as task=generate reads a decoded latent: release (sketch
                    # rows after the last extrusion dropped) | strict (the rows as decoded)
decode: fit         # fit (ours): candidates built and checked against the input, the nearest
                    # in Chamfer distance kept (deepcad_lit/lit/fit.py) | rules (ours): the most
                    # probable vector whose commands pass the release's rules | argmax (the paper's)
                    # fit.*: conf/fit/default.yaml (fit.candidates, fit.time_limit, fit.sources)
index: null         # the retrieval index; null: retrieval_index.h5 beside ckpt
device: cpu
batch_size: 32
workers: null       # processes building the solids; null: all cores; 0: here (no isolation)
timeout: 60         # seconds per solid (build + STEP + PNG)
code: true          # NAME.py beside NAME.step: the build123d script that rebuilds it
overwrite: false    # false: inputs whose NAME.h5 exists are skipped (resume)
progress: true
