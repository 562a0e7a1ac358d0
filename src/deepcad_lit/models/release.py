"""The DeepCAD release's autoencoder network, exactly (``arch="release"``; format.md section 8).

What it is beside this project's own network (:class:`~.autoencoder.CADTransformer`, the
paper's reading, ``arch="paper"``):

- Pre-norm blocks (``x + drop(attn(LN1(x)))``, ``x + drop(ff(LN2(x)))``) and one final
  LayerNorm after each stack, where ours are post-norm.
- The input embedding: the command, the 16 parameter embeddings of 64 (class 0 = "unused"
  held at zero) concatenated into a Linear to 256, a group embedding (the running count of
  EXT rows), a learned position of 62 rows.
- Keys masked from the first EOS on, that row included; z the tanh of a Linear of the mean
  over the rows BEFORE the first EOS (ours averages the first EOS row too).
- The decoder's input is its learned positions (dropout 0.1); z enters each block through
  ``linear_global`` (Linear 256 -> 256, no norm) added between the attention and the
  feed-forward, where ours is a one-key cross-attention closed form with its own norm.
- Dropout 0.1 on the attention weights while training (``attn_dropout``), as the release's
  ``nn.MultiheadAttention``.

Not in the release: a regression head for the regression representation (Alt-Regr,
``quantized=False``), so that Table 2's six methods train on one network. It is the base
class's, as :class:`~.autoencoder.CADTransformer` has it: each parameter embedded by value
through one Linear (no level table to start ordinally) and a head of ``1 +
n_discrete_classes`` numbers a parameter (the value, then the logits of f, b, u). Such a
network has no counterpart in the release's files: it does not export.

The heads, the parameter head's masked form and the argmax prediction are the base class's,
so the LightningModule, the loss and every task treat both networks alike. The speed levers of
ours hold here with exact results: the encoder runs on its valid rows only, in groups of
similar length; the decoder's first attention runs once for the whole batch at inference; the
last block computes only the rows the loss reads in training; bf16 attention as two matmuls.

:data:`RELEASE_KEYS` maps this module's parameter names to the release's state-dict keys
(:func:`state_dict_from_release`, :func:`state_dict_to_release`), so the release's
``ckpt_epoch*.pth`` files load here and this network's weights write back to them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import torch
from torch import nn

from ..cad import macro
from .autoencoder import (N_DISCRETE_CLASSES, CADNetwork, Dropout, LengthGroups, Packing,
                          SelfAttention)
from .embedding import CommandEmbedding, extrusion_groups


def rows_before_eos(command: torch.Tensor, eos_idx: int = macro.EOS_IDX) -> torch.Tensor:
    """(B, L) int -> (B, L) bool: the rows before the first EOS (that row excluded).

    >>> rows_before_eos(torch.tensor([[4, 0, 5, 3, 3]])).tolist()
    [[True, True, True, False, False]]
    """
    return (command == eos_idx).long().cumsum(dim=1) == 0


class PreNormBlock(nn.Module):
    """A pre-norm Transformer block, optionally with the release's ``linear_global`` of a
    global vector (the decoder's z) added between the attention and the feed-forward:

    ``x += drop(attn(norm1(x)))``; ``x += drop(cond(z))``; ``x += drop(ff(norm2(x)))``.
    """

    def __init__(self, d_model: int, n_heads: int, dim_ff: int, dropout: float,
                 d_cond: int | None = None, attn_dropout: float = 0.0):
        super().__init__()
        self.attn = SelfAttention(d_model, n_heads, attn_dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.cond = None if d_cond is None else nn.Linear(d_cond, d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, dim_ff), nn.ReLU(), Dropout(dropout),
                                nn.Linear(dim_ff, d_model))
        self.norm2 = nn.LayerNorm(d_model)
        self.drop = Dropout(dropout)

    def forward(self, x: torch.Tensor, groups: LengthGroups | None = None,
                cond: torch.Tensor | None = None, keep: Packing | None = None) -> torch.Tensor:
        """x (B, L, d) or packed (T, d) with ``groups``; cond (B, d_cond) -> the shape of x.

        x may be (1, L, d) with cond (B, d_cond) outside training (the decoder's first
        block, whose input is the same for every model): its attention runs once and the
        conditioning broadcasts it. ``keep``: return only these rows, packed (T, d)
        (everything after the attention works row by row)."""
        a = self.attn(self.norm1(x), groups)
        if cond is not None and x.shape[0] != cond.shape[0]:
            x, a = (t.expand(cond.shape[0], -1, -1) for t in (x, a))
        if keep is not None:
            x, a = keep.unpad(x), keep.unpad(a)
        x = x + self.drop(a)
        if self.cond is not None:
            c = self.cond(cond)
            x = x + self.drop(c[keep.batch_index] if keep is not None else c[:, None, :])
        return x + self.drop(self.ff(self.norm2(x)))


class ReleaseCADTransformer(CADNetwork):
    """The release's autoencoder (module docstring): (command (B, L), args (B, L, n)) ->
    z (B, d_z) -> (command logits (B, L, 6), parameter logits (B, L, n, 257)).

    Args: as :class:`~.autoencoder.CADTransformer`'s, with the release's defaults, and
        n_positions: rows of the encoder's position table (the release's max_len + 2).
        n_groups: rows of the group table (the release's max_len / 2 + 2).
    ``quantized=False`` (the regression representation) gives a regression head, which the
    release does not have (module docstring): parameter outputs (B, L, n, 1 +
    n_discrete_classes), ``n_discrete_classes`` 0 then meaning the paper network's
    :data:`~.autoencoder.N_DISCRETE_CLASSES`.
    """

    arch = "release"

    def __init__(self, n_args: int = macro.N_ARGS, d_model: int = 256, n_heads: int = 8,
                 n_layers_enc: int = 4, n_layers_dec: int = 4, dim_ff: int = 512,
                 dropout: float = 0.1, d_z: int = 256, arg_embed_dim: int = 64,
                 n_commands: int = macro.N_COMMANDS, max_len: int = macro.MAX_TOTAL_LEN,
                 n_arg_classes: int = macro.ARGS_N_CLASSES, quantized: bool = True,
                 discrete_args: tuple[int, ...] | list[int] = (),
                 n_discrete_classes: int = 0, attn_dropout: float = 0.1,
                 n_positions: int | None = None, n_groups: int | None = None,
                 arg_embed_init: str = "normal"):
        super().__init__()
        if not quantized and not n_discrete_classes:
            n_discrete_classes = N_DISCRETE_CLASSES     # f, b, u keep a classification head
        n_positions = n_positions or max_len + 2
        n_groups = n_groups or max_len // 2 + 2
        self.config = dict(
            arch=self.arch, n_args=n_args, d_model=d_model, n_heads=n_heads,
            n_layers_enc=n_layers_enc, n_layers_dec=n_layers_dec, dim_ff=dim_ff,
            dropout=dropout, d_z=d_z, arg_embed_dim=arg_embed_dim, n_commands=n_commands,
            max_len=max_len, n_arg_classes=n_arg_classes, quantized=bool(quantized),
            discrete_args=[int(i) for i in discrete_args],
            n_discrete_classes=n_discrete_classes, attn_dropout=attn_dropout,
            n_positions=n_positions, n_groups=n_groups,
            arg_embed_init=arg_embed_init)
        self.n_args, self.max_len, self.quantized = n_args, max_len, bool(quantized)
        self.n_arg_classes = n_arg_classes
        self.n_out = n_arg_classes if quantized else 1 + n_discrete_classes
        self.discrete_args = tuple(int(i) for i in discrete_args)
        self.n_discrete_classes = n_discrete_classes
        self.embedding = CommandEmbedding(n_args, d_model, arg_embed_dim, n_commands, max_len,
                                          n_arg_classes, self.quantized, dropout,
                                          n_positions=n_positions, n_groups=n_groups,
                                          padding_idx=0,
                                          arg_init=arg_embed_init)
        self.encoder = nn.ModuleList(
            PreNormBlock(d_model, n_heads, dim_ff, dropout, attn_dropout=attn_dropout)
            for _ in range(n_layers_enc))
        self.encoder_norm = nn.LayerNorm(d_model)
        self.bottleneck = nn.Linear(d_model, d_z)
        self.decoder_pos = nn.Embedding(max_len, d_model)
        self.decoder_drop = Dropout(dropout)
        self.decoder = nn.ModuleList(
            PreNormBlock(d_model, n_heads, dim_ff, dropout, d_cond=d_z,
                         attn_dropout=attn_dropout)
            for _ in range(n_layers_dec))
        self.decoder_norm = nn.LayerNorm(d_model)
        self.command_head = nn.Linear(d_model, n_commands)
        self.args_head = nn.Linear(d_model, n_args * self.n_out)

    # --- encoder ---------------------------------------------------------------------
    def encode(self, command: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """command (B, L) int, args (B, L, n) int levels (float values for
        regression) -> z (B, d_z).

        Only the rows before the first EOS are embedded and encoded (packed in groups of
        similar length, :class:`LengthGroups`): the release masks the other keys and
        averages these rows only, so the rest changes nothing. A model with no such row
        (an EOS first) is read as its first row alone (the release would give NaN).
        """
        mask = rows_before_eos(command)
        mask[:, 0] |= ~mask.any(dim=1)
        groups = LengthGroups(mask, n_groups=min(8, max(1, len(command) // 16)))
        flat = groups.index
        x = self.embedding(command.flatten()[flat], args.reshape(-1, args.shape[-1])[flat],
                           flat % command.shape[1], extrusion_groups(command).flatten()[flat])
        for block in self.encoder:
            x = block(x, groups)
        return torch.tanh(self.bottleneck(groups.mean(self.encoder_norm(x))))

    # --- decoder ---------------------------------------------------------------------
    def decode_hidden(self, z: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, d_z) -> the decoder's output after its final norm (B, L, d); given rows
        (B, L) bool, only those rows, packed (T, d) in row-major order."""
        x = self.decoder_pos.weight.unsqueeze(0)                    # (1, L, d)
        if self.training and self.decoder_drop.p:     # a dropout mask of its own per model
            x = x.expand(len(z), -1, -1)
        x = self.decoder_drop(x)
        last = len(self.decoder) - 1
        keep = None if rows is None else Packing(rows)
        for i, block in enumerate(self.decoder):
            x = block(x, cond=z, keep=keep if i == last else None)
        return self.decoder_norm(x)


# --- the release's state-dict keys -------------------------------------------------------

# a block's parts: (this module's name in the block, the release's in its layer)
_BLOCK_KEYS = ((r"attn\.qkv\.weight", r"self_attn.in_proj_weight"),
               (r"attn\.qkv\.bias", r"self_attn.in_proj_bias"),
               (r"attn\.out\.(weight|bias)", r"self_attn.out_proj.\2"),
               (r"cond\.(weight|bias)", r"linear_global.\2"),
               (r"ff\.0\.(weight|bias)", r"linear1.\2"),
               (r"ff\.3\.(weight|bias)", r"linear2.\2"),
               (r"norm([12])\.(weight|bias)", r"norm\2.\3"))

# (this module's name, the release's), as regular expressions over whole names
RELEASE_KEYS: tuple[tuple[str, str], ...] = (
    (r"embedding\.command\.weight", r"encoder.embedding.command_embed.weight"),
    (r"embedding\.arg\.weight", r"encoder.embedding.arg_embed.weight"),
    (r"embedding\.arg_proj\.(weight|bias)", r"encoder.embedding.embed_fcn.\1"),
    (r"embedding\.group\.weight", r"encoder.embedding.group_embed.weight"),
    (r"embedding\.pos\.weight", r"encoder.embedding.pos_encoding.pos_embed.weight"),
    *((rf"{stack}\.(\d+)\.{ours}", rf"{stack}.{stack}.layers.\1.{theirs}")
      for stack in ("encoder", "decoder") for ours, theirs in _BLOCK_KEYS),
    (r"encoder_norm\.(weight|bias)", r"encoder.encoder.norm.\1"),
    (r"bottleneck\.(weight|bias)", r"bottleneck.bottleneck.0.\1"),
    (r"decoder_pos\.weight", r"decoder.embedding.PE.pos_embed.weight"),
    (r"decoder_norm\.(weight|bias)", r"decoder.decoder.norm.\1"),
    (r"command_head\.(weight|bias)", r"decoder.fcn.command_fcn.\1"),
    (r"args_head\.(weight|bias)", r"decoder.fcn.args_fcn.\1"),
)

# the release's int64 buffers 0..n-1 (n, 1): row indices, not weights
RELEASE_POSITION_BUFFERS = ("encoder.embedding.pos_encoding.position",
                            "decoder.embedding.PE.position")


def rename(name: str, pairs: tuple[tuple[str, str], ...]) -> str | None:
    for pattern, template in pairs:
        if re.fullmatch(pattern, name):
            return re.sub(pattern, template, name)
    return None


def _inverse(ours: str, theirs: str) -> tuple[str, str]:
    """A (pattern, template) pair read the other way: the release's name -> ours."""
    groups = re.findall(r"\([^)]*\)", ours)                  # ours' capturing groups
    pattern = re.escape(theirs)
    for i, group in enumerate(groups, 1):
        pattern = pattern.replace(re.escape(f"\\{i}"), group)
    counter = iter(range(1, len(groups) + 1))
    template = re.sub(r"\([^)]*\)", lambda m: f"\\{next(counter)}", ours)
    return pattern, template.replace("\\.", ".")


_FROM_RELEASE = tuple(_inverse(ours, theirs) for ours, theirs in RELEASE_KEYS)


def release_config(state: Mapping[str, torch.Tensor]) -> dict:
    """The constructor arguments of :class:`ReleaseCADTransformer` that fit a release
    state dict (its sizes read from the tensors' shapes)."""
    n_classes, arg_dim = state["encoder.embedding.arg_embed.weight"].shape
    n_commands, d_model = state["encoder.embedding.command_embed.weight"].shape
    layers = {m.group(1) for k in state
              if (m := re.match(r"encoder\.encoder\.layers\.(\d+)\.", k))}
    dec_layers = {m.group(1) for k in state
                  if (m := re.match(r"decoder\.decoder\.layers\.(\d+)\.", k))}
    return dict(
        n_args=state["encoder.embedding.embed_fcn.weight"].shape[1] // arg_dim,
        d_model=d_model, n_layers_enc=len(layers), n_layers_dec=len(dec_layers),
        dim_ff=state["encoder.encoder.layers.0.linear1.weight"].shape[0],
        d_z=state["bottleneck.bottleneck.0.weight"].shape[0], arg_embed_dim=arg_dim,
        n_commands=n_commands, max_len=state["decoder.embedding.PE.pos_embed.weight"].shape[0],
        n_arg_classes=n_classes,
        n_positions=state["encoder.embedding.pos_encoding.pos_embed.weight"].shape[0],
        n_groups=state["encoder.embedding.group_embed.weight"].shape[0])


def state_dict_from_release(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The release's ``model_state_dict`` -> this module's state dict (same tensors).

    Raises ValueError naming the keys that are neither the release's weights nor its
    position buffers."""
    out, unknown = {}, []
    for name, tensor in state.items():
        if name in RELEASE_POSITION_BUFFERS:
            continue
        ours = rename(name, _FROM_RELEASE)
        if ours is None:
            unknown.append(name)
        else:
            out[ours] = tensor
    if unknown:
        raise ValueError(f"not keys of the release's autoencoder: {', '.join(unknown[:5])}"
                         f"{' ...' if len(unknown) > 5 else ''}")
    return out


def state_dict_to_release(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """This module's state dict -> the release's ``model_state_dict``, in the release's key
    order (its module order), with its position buffers."""
    renamed = {}
    for name, tensor in state.items():
        theirs = rename(name, RELEASE_KEYS)
        if theirs is None:
            raise ValueError(f"{name} has no counterpart in the release's autoencoder")
        renamed[theirs] = tensor
    n_positions = renamed["encoder.embedding.pos_encoding.pos_embed.weight"].shape[0]
    max_len = renamed["decoder.embedding.PE.pos_embed.weight"].shape[0]
    renamed[RELEASE_POSITION_BUFFERS[0]] = torch.arange(n_positions).unsqueeze(1)
    renamed[RELEASE_POSITION_BUFFERS[1]] = torch.arange(max_len).unsqueeze(1)
    return dict(sorted(renamed.items(), key=lambda kv: _release_order(kv[0])))


def _release_order(key: str) -> tuple:
    """Sort key of the release's state dict: module order (embedding, layers, norm, ...)."""
    top = ["encoder.embedding.command_embed", "encoder.embedding.arg_embed",
           "encoder.embedding.embed_fcn", "encoder.embedding.group_embed",
           "encoder.embedding.pos_encoding.position", "encoder.embedding.pos_encoding",
           "encoder.encoder.layers", "encoder.encoder.norm", "bottleneck",
           "decoder.embedding.PE.position", "decoder.embedding.PE", "decoder.decoder.layers",
           "decoder.decoder.norm", "decoder.fcn.command_fcn", "decoder.fcn.args_fcn"]
    rank = next(i for i, prefix in enumerate(top) if key.startswith(prefix))
    layer = re.search(r"layers\.(\d+)\.", key)
    inner = ["self_attn.in_proj_weight", "self_attn.in_proj_bias", "self_attn.out_proj",
             "linear_global", "linear1", "linear2", "norm1", "norm2"]
    sub = next((i for i, p in enumerate(inner) if p in key), 0) if layer else 0
    return rank, int(layer.group(1)) if layer else 0, sub, key.endswith("bias")


__all__ = ["ReleaseCADTransformer", "PreNormBlock", "rows_before_eos", "RELEASE_KEYS",
           "RELEASE_POSITION_BUFFERS", "rename",
           "release_config", "state_dict_from_release", "state_dict_to_release"]
