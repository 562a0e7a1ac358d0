"""The command embedding of DeepCAD (paper section 3.2, "Embedding").

``e(C_i) = e_cmd + e_param + e_pos`` in R^d:

- ``e_cmd = W_cmd delta_c``: a learned vector per command type;
- ``e_param = W_a flat(W_b delta_p)``: every parameter (an int in [-1, 255], shifted by +1 so that
  "unused" = -1 is class 0 of 257) is embedded by ONE shared matrix W_b (``arg_embed_dim`` x 257;
  the paper's 256, the release's 64), the ``n_args`` embeddings are concatenated and projected to
  d by W_a (d x n_args*arg_embed_dim);
- ``e_pos = W_pos delta_i``: a learned vector per row index;
- the release's network adds ``e_group = W_group delta_g``, a learned vector per group (the
  running count of EXT rows up to and including the row), and keeps class 0 ("unused") of
  W_b at zero (``padding_idx``): ``n_groups`` and ``padding_idx``.

Speed: ``W_a flat(W_b delta_p)`` is linear in the one-hot vectors, so it equals
``sum_j T[j, p_j]`` with the table ``T[j] = W_a[:, j] W_b`` (n_args x 257 x d). Building T costs
n_args*257*E*d multiply-adds once per step; the direct form costs n_args*E*d per row. For more
than 257 rows (any training batch) the table is the cheaper of the two -- 60x cheaper at batch
256 -- and it has the same parameters and gradients. Fewer rows (one model at inference) take the
direct form.

Initialisation of W_b (``arg_init``): ``normal`` is nn.Embedding's (each level a random vector,
as the paper and the release); ``ordinal`` starts each level at sines and cosines of the level
(wavelengths 8 to 1024 levels, :func:`ordinal_table`), so that neighbouring levels start close
and far ones apart. A level's row is learned from the rows that hold it, and a small data set
holds each of the 256 levels of a parameter a few times, so the encoder otherwise has to learn
from those few that level 100 is near 101. Only the start differs: the parameters, their shapes
and what a checkpoint holds are the same (the release's network still exports exactly).

For the regression representation (Alt-Regr, continuous parameters in [-1, 1]) the parameters
are not classes: ``e_param = W_a p`` on the raw values (unused = -1, which the command embedding
disambiguates). It has no W_b, so an ``ordinal`` start is refused rather than ignored.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..cad import macro


ARG_INITS = ("normal", "ordinal")


def ordinal_table(levels: int, dim: int) -> torch.Tensor:
    """(levels, dim): row ``l`` = sin and cos of ``2 pi l / w`` for ``dim // 2`` wavelengths
    ``w`` from 8 to 1024 levels (geometric), times sqrt(2) so that each entry has the unit
    variance of nn.Embedding's normal start; an odd ``dim`` ends in a column of zeros.

    >>> t = ordinal_table(256, 64)
    >>> t.shape, round(float(t.square().mean()), 1)
    (torch.Size([256, 64]), 1.0)
    >>> near = torch.cosine_similarity(t[100], t[101], dim=0)
    >>> far = torch.cosine_similarity(t[100], t[200], dim=0)
    >>> bool(near > 0.95), bool(far < 0.5)
    (True, True)
    """
    half = dim // 2
    level = torch.arange(levels, dtype=torch.float64).unsqueeze(1)
    wavelength = 8.0 * (1024.0 / 8.0) ** (torch.arange(half, dtype=torch.float64)
                                          / max(half - 1, 1))
    angle = 2 * torch.pi * level / wavelength
    table = torch.cat([torch.sin(angle), torch.cos(angle)], dim=1) * 2 ** 0.5
    if dim % 2:
        table = torch.cat([table, torch.zeros(levels, 1, dtype=table.dtype)], dim=1)
    return table.float()


class CommandEmbedding(nn.Module):
    """Embed a batch of command rows.

    Args:
        n_args: parameters per row (16 for the release vector).
        d_model: embedding size d.
        arg_embed_dim: size of one parameter's embedding (W_b's rows).
        n_commands: command types.
        max_len: rows per sequence (positional embeddings).
        n_arg_classes: classes per quantised parameter (256 levels + "unused").
        quantized: False for the regression representation (float parameters).
        dropout: dropout on the summed embedding.
        n_positions: rows of the positional table (default max_len; the release's 62).
        n_groups: rows of the group table (0: no group embedding; the release's 32).
        padding_idx: a class of W_b held at zero, no gradient (the release's 0, "unused").
        arg_init: ``normal`` (nn.Embedding's) or ``ordinal`` (:func:`ordinal_table` for the
            levels; the unused class keeps its normal or zero start).
    """

    def __init__(self, n_args: int, d_model: int, arg_embed_dim: int, n_commands: int,
                 max_len: int, n_arg_classes: int, quantized: bool = True, dropout: float = 0.1,
                 n_positions: int | None = None, n_groups: int = 0,
                 padding_idx: int | None = None, arg_init: str = "normal"):
        super().__init__()
        if arg_init not in ARG_INITS:
            raise ValueError(f"arg_init must be one of {ARG_INITS}, got {arg_init!r}")
        if arg_init == "ordinal" and not quantized:
            raise ValueError("arg_init='ordinal' starts the table of parameter levels (W_b); "
                             "the regression representation has none (its values go "
                             "through a Linear): use 'normal' (model.net.arg_embed_init)")
        self.n_args, self.n_arg_classes, self.quantized = n_args, n_arg_classes, quantized
        self.padding_idx = padding_idx
        self.command = nn.Embedding(n_commands, d_model)
        if quantized:
            self.arg = nn.Embedding(n_arg_classes, arg_embed_dim,             # W_b, shared
                                    padding_idx=padding_idx)
            if arg_init == "ordinal":
                with torch.no_grad():
                    self.arg.weight[1:] = ordinal_table(n_arg_classes - 1, arg_embed_dim)
            self.arg_proj = nn.Linear(n_args * arg_embed_dim, d_model)     # W_a
            offsets = torch.arange(n_args) * n_arg_classes
            self.register_buffer("arg_offsets", offsets, persistent=False)
        else:
            self.arg_proj = nn.Linear(n_args, d_model)
        self.pos = nn.Embedding(n_positions or max_len, d_model)
        self.group = nn.Embedding(n_groups, d_model) if n_groups else None
        self.dropout = nn.Dropout(dropout)

    def arg_table(self) -> torch.Tensor:
        """T (n_args * n_arg_classes, d): row ``j * 257 + c`` is parameter j at class c."""
        d = self.arg_proj.out_features
        w_a = self.arg_proj.weight.view(d, self.n_args, -1).transpose(0, 1)   # (n_args, d, E)
        w_b = self.arg.weight
        if self.padding_idx is not None:     # as nn.Embedding's padding row: zero, no gradient
            w_b = w_b.index_fill(0, torch.tensor([self.padding_idx], device=w_b.device), 0.0)
        table = torch.matmul(w_b, w_a.transpose(1, 2))                        # (n_args, C, d)
        return table.reshape(self.n_args * self.n_arg_classes, d)

    def embed_args(self, args: torch.Tensor) -> torch.Tensor:
        """args (..., n_args) -> e_param (..., d)."""
        if not self.quantized:
            return self.arg_proj(args.to(self.arg_proj.weight.dtype))
        classes = args.long() + 1                                        # -1 (unused) -> 0
        rows = classes.numel() // self.n_args
        if rows <= self.n_arg_classes:                                   # few rows: direct form
            return self.arg_proj(self.arg(classes).flatten(-2))
        index = (classes + self.arg_offsets).view(rows, self.n_args)
        out = F.embedding_bag(index, self.arg_table(), mode="sum") + self.arg_proj.bias
        return out.view(*args.shape[:-1], -1)

    def forward(self, command: torch.Tensor, args: torch.Tensor,
                positions: torch.Tensor | None = None, groups: torch.Tensor | None = None
                ) -> torch.Tensor:
        """command (...) int, args (..., n_args), positions (...) int row indices
        (default: the last axis of command is the row axis), groups (...) int (with a group
        table only; default: counted along the last axis of command) -> (..., d)."""
        if positions is None:
            positions = torch.arange(command.shape[-1], device=command.device)
        e = self.command(command.long()) + self.embed_args(args) + self.pos(positions)
        if self.group is not None:
            if groups is None:
                groups = extrusion_groups(command)
            e = e + self.group(groups)
        return self.dropout(e)


def extrusion_groups(command: torch.Tensor, ext_idx: int = macro.EXT_IDX) -> torch.Tensor:
    """(..., L) int -> (..., L) int64: the count of EXT rows up to and including each row
    (the release's group index of a row; format.md section 8).

    >>> extrusion_groups(torch.tensor([[4, 0, 5, 4, 2, 5, 3]])).tolist()
    [[0, 0, 1, 1, 1, 2, 2]]
    """
    return (command == ext_idx).long().cumsum(dim=-1)
