# @package _global_
# Pictures of models: one PNG per STEP / vector / JSON file and a captioned gallery.png.
#   python -m deepcad_lit task=render input=FILE_OR_DIR [out=DIR] [size=256] [overwrite=true]
# Each model is built and drawn in a fault-isolated worker (a file that does not parse, or a
# model the kernel rejects, gets its reason as the gallery caption); headless, no GPU.
task_name: render
entry: deepcad_lit.tasks.render.run
input: ???          # a .step/.stp/.h5/.json file, or a folder of them (searched recursively)
out: null           # where the PNGs go; null: the run dir
size: 256           # pixels per side of each picture
overwrite: false    # false: a rerun keeps the PNGs already there
gallery_max: 100    # at most this many tiles in gallery.png (the first ones, sorted by name)
workers: null       # processes; null: all cores
timeout: 30         # seconds per model (build + draw); past it the model fails
progress: true      # a Rich progress bar
