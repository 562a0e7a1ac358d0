# @package _global_
# Alt-Rel (Table 2): curve positions relative to the previous curve (deepcad_lit.data.variants:
# offsets stored as (d + 128) mod 256). The main job's recipe (main.yaml; ours.yaml says what
# of it and of budget=null). The ordinal targets and start treat the offsets' levels as a
# line, not a circle: an offset near +-128 (rare) has its wrapped neighbour far away.
defaults:
  - main
  - _self_

method: Alt-Rel
tags: [autoencoder, ablation, rel]

data:
  representation: rel
  augment: false
budget: null       # the model's own schedule; budget=MINUTES bounds it (ours.yaml)
