# @package _global_
# Random models from the latent GAN: vectors (out_vec), STEP, STL and PNG per valid model,
# status.json, report.json and gallery.png in `out` (null: <run dir>/generated).
#   python -m deepcad_lit task=generate ckpt=LGAN.ckpt n=1000 out=DIR [valid_only=true]
#   python -m deepcad_lit task=generate ckpt=LGAN.ckpt n=1000 out=DIR truncation=1.0
#   python -m deepcad_lit task=generate ckpt=ckpt_epoch200000.pth ae=ckpt_epoch1000.pth
task_name: generate
entry: deepcad_lit.tasks.generate.run
ckpt: ???              # a latent GAN checkpoint (task=train_lgan: checkpoints/lgan.ckpt), or
                       # the release's ckpt_epoch200000.pth
ae_ckpt: null          # null: the autoencoder the GAN checkpoint names (its hash must match);
                       # required for a release GAN file (it names none)
ae: null               # the same as ae_ckpt (ae=ckpt_epoch1000.pth)
n: 1000
out: null
valid_only: false      # true: draw until n models are valid (at most n x max_draw_factor):
                       # resampling, and report.json says so (sampling)
truncation: null       # null: the GAN's noise is N(0, 1), the paper's; TAU (> 0): the normal
                       # truncated to [-TAU, TAU] (each coordinate drawn again while |n| > TAU),
                       # not the paper's protocol; report.json and the gallery name it
protocol: release      # release: built by the release's rules (sketch rows after the last
                       # extrusion dropped), the strict count beside; strict: as decoded
max_draw_factor: 4.0
batch: 256             # latents decoded at once
device: cpu
workers: null          # solid-building processes; null: all cores
timeout: 30            # seconds per model
step: true
stl: true
png: true
code: true             # NNNNNN.py beside each STEP: the build123d script that rebuilds it
size: 256              # picture size, pixels
gallery_n: 64          # models in gallery.png
progress: true
