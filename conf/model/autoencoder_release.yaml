# The DeepCAD release's autoencoder network, exactly (format.md section 8): pre-norm blocks
# with a final LayerNorm after each stack, 64-wide parameter embeddings into a Linear, group
# embeddings, z from the mean over the rows before the first EOS, z added to each decoder
# block by a Linear before its feed-forward, dropout 0.1 on the attention weights. Its
# checkpoints load from and export to the release's ckpt_epoch*.pth (task=import_release,
# task=export_release). Trained by the same module, loss, data and tasks as model=autoencoder;
# the release's own recipe: Adam 1e-3, a 2000-step linear warm-up, gradient clipping 1.0.
# The main job's recipe (conf/experiment/main.yaml) and with it Table 2's six experiments use
# it at 128 / 2 + 2 / 256; quantised representations, and Alt-Regr's regression head, which
# the release does not have (models/release.py).
defaults:
  - autoencoder
  - _self_

net:
  _target_: deepcad_lit.models.release.ReleaseCADTransformer.from_representation
  attn_dropout: 0.1   # the release's nn.MultiheadAttention dropout
  arg_embed_dim: 64   # the release's
