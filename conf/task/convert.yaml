# @package _global_
# DeepCAD JSON tree -> cad_vec tree (+ report.json, + packed vectors.h5); resumable.
#   python -m deepcad_lit task=convert source=../shared/data/deepcad/cad_json/0001 out=data/x
task_name: convert
entry: deepcad_lit.tasks.convert.run
source: ???         # folder of XXXX/ID.json (or flat ID.json)
out: ???            # gets cad_vec/XXXX/ID.h5, report.json, journal.jsonl, vectors.h5
encoding: release   # release (the published vectors' phi) | faithful (full atan2 azimuth)
workers: null       # processes; null: all cores
pack: true          # also write out/vectors.h5 (all vectors padded to 60 rows, int16)
progress: true      # a Rich progress bar
