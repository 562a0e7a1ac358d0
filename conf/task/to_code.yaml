# @package _global_
# Models as editable build123d scripts that rebuild their solids exactly: a JSON or .h5 file
# -> out/NAME.py; a folder of them -> a script each; a converted data folder (cad_vec/) ->
# out/XXXX/ID.py and out/code.jsonl ({id, split, code} in the split's order). Resumable.
#   python -m deepcad_lit task=to_code input=FILE_OR_DIR out=DIR
task_name: to_code
entry: deepcad_lit.tasks.to_code.run
input: ???          # a .json / .h5 file, a folder of them, or a converted data folder
out: null           # null: the run dir
scale: null         # every length times this (null: 1): a vector's normalised units, or a
                    # JSON's own (normalize=true: the normalised frame first)
normalize: false    # a JSON: false writes its own units, true the normalised frame
protocol: null      # a vector's rows: null as they are | release / strict: read as a
                    # generated vector (task=generate's protocols)
flavour: build123d  # the only one: CadQuery does not install beside the pinned OCP (README)
split_file: null    # a data folder's JSONL order; null: input/train_val_test_split.json
workers: null       # solid-building processes; null: all cores; 0: here (no isolation)
timeout: 60         # seconds per model
overwrite: false    # false: models whose script exists are skipped (resume)
progress: true
