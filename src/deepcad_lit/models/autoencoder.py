"""The DeepCAD Transformer autoencoder (paper section 3.2; supplement "Network Architecture").

Encoder: command embedding -> 4 post-norm Transformer blocks (8 heads, feed-forward 512,
dropout 0.1) -> mean over the non-padding rows -> Linear + tanh -> z (256).
Decoder: learned constant embeddings (one per row) -> 4 blocks of the same size, each
conditioned on z -> a command head (6 logits per row) and a parameter head (n_args x 257 logits
per row). Feed-forward, not autoregressive: all 60 rows come out at once.

Decisions the paper leaves open (format.md section 7 settles most):

- Non-padding rows = the rows up to AND including the first EOS: the first EOS ends the model
  (format.md section 1: "after the last extrusion one EOS; then EOS padding"), the rest is
  padding. The encoder's attention ignores the padding rows and z averages the rest; the command
  loss covers exactly the same rows.
- z conditions every decoder layer as a one-token memory for cross-attention. Attention over a
  single key has weight 1, so that cross-attention is exactly ``W_o (W_v z + b_v) + b_o``: a
  linear map of z added (residual + LayerNorm) to every row. We compute it in that closed form --
  the paper's "attending to the latent vector z" and the release's per-layer projection of z are
  the same function, and this costs one (B, d) matmul per layer instead of an attention.
- The parameter head keeps 257 classes (class 0 = unused), the release's choice, so every
  parameter has a target; the loss scores used parameters only (mask from the gt command), so
  class 0 is only ever learned through the embedding side.
- The regression variant (Alt-Regr, ``quantized=False``): the parameter head emits per parameter
  ``1 + n_discrete_classes`` numbers: channel 0 is the regressed value (continuous parameters,
  MSE), channels 1.. the logits of a discrete parameter (f, b, u; cross-entropy).

Shapes: B batch, L = max_len rows (60), n = n_args, C = n_arg_classes (257).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..cad import macro
from .embedding import CommandEmbedding

# The largest class count of a discrete parameter: f (2), b (4 operations), u (3 extent types).
N_DISCRETE_CLASSES = max(2, len(macro.EXTRUDE_OPERATIONS), len(macro.EXTENT_TYPES))


def valid_rows(command: torch.Tensor, eos_idx: int = macro.EOS_IDX) -> torch.Tensor:
    """(B, L) int -> (B, L) bool: the rows up to and including the first EOS.

    >>> valid_rows(torch.tensor([[4, 0, 5, 3, 3]])).tolist()
    [[True, True, True, True, False]]
    """
    is_eos = (command == eos_idx).long()
    return (is_eos.cumsum(dim=1) - is_eos) == 0


class Packing:
    """The chosen rows of a padded (B, L) batch, packed into T = mask.sum() rows: the rows
    the decoder's last block computes in training (those the loss scores)."""

    def __init__(self, mask: torch.Tensor):
        self.mask = mask                                          # (B, L) bool
        self.shape = mask.shape
        self.index = mask.flatten().nonzero().squeeze(1)          # (T,) flat row positions
        self.batch_index = self.index // mask.shape[1]            # (T,) the model of each row
        self.counts = mask.sum(dim=1)                             # (B,) rows per model

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        """(B, L, c) -> (T, c)."""
        return x.reshape(-1, x.shape[-1]).index_select(0, self.index)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """(T, c) -> (B, c): the mean over each model's rows."""
        total = x.new_zeros(self.shape[0], x.shape[-1]).index_add(0, self.batch_index, x)
        return total / self.counts.unsqueeze(1).to(x.dtype)


class LengthGroups:
    """The valid rows of a padded (B, L) batch, packed into T rows, for the encoder.

    The encoder's linear layers, norms and dropouts run on the packed rows only (the real
    models average ~15 of 60 rows, so this is ~4x less work). Attention pads each group of
    models of similar length to its own longest model: the models are sorted by length and split into
    ``n_groups`` groups, and the packed rows are ordered group by group. Attention costs
    ~B L^2; the real models average ~15 rows of up to 60, so padding everything to the
    longest one did ~4x the work. Results are the same: padding keys are masked either way.
    """

    def __init__(self, mask: torch.Tensor, n_groups: int = 1):
        batch, length = mask.shape
        self.counts = mask.sum(dim=1)                             # (B,) rows per model
        order = torch.argsort(self.counts, stable=True)
        self.groups: list[tuple[int, int, torch.Tensor, torch.Tensor]] = []
        index, batch_index, start = [], [], 0
        for models in torch.tensor_split(order, max(1, min(n_groups, batch))):
            longest = int(self.counts[models].max())
            sub = mask[models, :longest].contiguous()             # (b, l) bool
            local = sub.flatten().nonzero().squeeze(1)            # (t,) in the (b * l) layout
            owner = models[local // longest]
            index.append(owner * length + local % longest)
            batch_index.append(owner)
            self.groups.append((start, start + len(local), sub, local))
            start += len(local)
        self.index = torch.cat(index)            # (T,) flat positions in (B, L), group order
        self.batch_index = torch.cat(batch_index)  # (T,) the model of each packed row
        self.shape = mask.shape

    def attend(self, qkv: torch.Tensor, attention) -> torch.Tensor:
        """qkv (T, c) -> ``attention(padded (b, l, c), mask (b, l))`` per group -> (T, c')."""
        out = []
        for start, end, sub, local in self.groups:
            b, l = sub.shape
            padded = qkv.new_zeros(b * l, qkv.shape[-1]).index_copy(0, local, qkv[start:end])
            y = attention(padded.view(b, l, -1), sub)
            out.append(y.reshape(b * l, -1).index_select(0, local))
        return torch.cat(out)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """(T, c) -> (B, c): the mean over each model's rows."""
        total = x.new_zeros(self.shape[0], x.shape[-1]).index_add(0, self.batch_index, x)
        return total / self.counts.unsqueeze(1).to(x.dtype)


# dtype -> (the integer lane of its size, the bit pattern of 1.0)
_LANES = {torch.float32: (torch.int32, 0x3F800000), torch.bfloat16: (torch.int16, 0x3F80),
          torch.float16: (torch.int16, 0x3C00)}


def keep_mask(shape: torch.Size | tuple[int, ...], p: float, dtype: torch.dtype,
              device: torch.device) -> tuple[torch.Tensor, float]:
    """A dropout keep-mask of ``dtype`` (1.0 kept, 0.0 dropped) and its keep probability.

    Built with integer ops from 64-bit random words, each giving 2 (float32) or 4 (16-bit
    floats) lanes of 31 / 15 random bits: lane >= threshold (the sign of lane - threshold,
    by an arithmetic shift) selects the bit pattern of 1.0, so no float draw, comparison or
    conversion runs. On the CPU this is ~2x cheaper than ``rand_like(x) >= p`` (dropout's
    draws were ~13% of a CPU training step). Each element keeps with probability
    ``1 - round(p * 2^b) / 2^b`` (b = 31 or 15 bits: p to 3e-5 or better), returned exactly.
    """
    lane, one = _LANES[dtype]
    bits = 31 if lane == torch.int32 else 15
    n = 1
    for s in shape:
        n *= int(s)
    per_word = 8 // torch.tensor([], dtype=lane).element_size()
    threshold = int(round(p * (1 << bits)))
    words = torch.empty((n + per_word - 1) // per_word, dtype=torch.int64,
                        device=device).random_()
    lanes = words.view(lane)[:n].bitwise_and_((1 << bits) - 1)   # uniform in [0, 2^bits)
    lanes.sub_(threshold).bitwise_right_shift_(bits).bitwise_not_().bitwise_and_(one)
    return lanes.view(dtype).view(shape), 1.0 - threshold / (1 << bits)


class Dropout(nn.Dropout):
    """``nn.Dropout`` with a cheaper mask on the CPU (:func:`keep_mask`): the same Bernoulli
    distribution up to p's resolution, the kept values scaled by 1 / keep probability.
    Elsewhere, and for dtypes without a mask recipe: F.dropout."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (not self.training or self.p == 0 or x.device.type != "cpu"
                or x.dtype not in _LANES):
            return super().forward(x)
        keep, prob = keep_mask(x.shape, self.p, x.dtype, x.device)
        return (x * keep).mul_(1.0 / prob)


class SelfAttention(nn.Module):
    """Multi-head self-attention: torch's fused ``scaled_dot_product_attention``, or for bf16
    on the CPU two batched matmuls (:meth:`_math_attention`, the same function).

    ``attn_dropout`` (dropout on the attention weights) is 0 by default: on CPU it forces the
    unfused math kernel, ~10x slower with a key mask, while the blocks' residual and
    feed-forward dropout (``dropout``) stays as the paper has it.
    """

    def __init__(self, d_model: int, n_heads: int, attn_dropout: float = 0.0):
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} is not a multiple of n_heads={n_heads}")
        self.n_heads, self.attn_dropout = n_heads, attn_dropout
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, x: torch.Tensor, groups: LengthGroups | None = None) -> torch.Tensor:
        """x (B, L, d) (every key attended), or packed rows (T, d) with their ``groups``
        (keys limited to the model's own rows) -> the same shape."""
        qkv = self.qkv(x)
        y = self._attend(qkv, None) if groups is None else groups.attend(qkv, self._attend)
        return self.out(y)

    def _attend(self, qkv: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """(B, L, 3d) and the valid keys (B, L) bool or None -> (B, L, d)."""
        batch, length, d3 = qkv.shape
        d = d3 // 3
        q, k, v = (qkv.view(batch, length, 3, self.n_heads, d // self.n_heads)
                   .permute(2, 0, 3, 1, 4))
        key_mask = None if mask is None else mask[:, None, None, :]
        if q.device.type == "cpu" and torch.is_grad_enabled() and (
                q.dtype == torch.bfloat16 or (self.training and self.attn_dropout)):
            y = self._math_attention(q, k, v, key_mask)
        else:
            y = F.scaled_dot_product_attention(
                q, k, v, attn_mask=key_mask,
                dropout_p=self.attn_dropout if self.training else 0.0)
        return y.transpose(1, 2).reshape(batch, length, d)

    def _math_attention(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                        key_mask: torch.Tensor | None) -> torch.Tensor:
        """softmax(q k^T / sqrt(d_head)) v with two batched matmuls, the softmax in float32.

        For training in bf16 on the CPU: there torch's fused kernel computes its backward ~5x
        slower than these matmuls (60 rows are too few for its tiling), while the matmuls run
        on the CPU's bf16 units. Also for training with dropout on the attention weights on
        the CPU (the fused kernel has no CPU dropout path; its fallback is this same math).
        fp32 without attention dropout, and inference in any precision, keep the fused
        kernel (faster there).
        """
        scores = (q @ k.transpose(-1, -2)) * (q.shape[-1] ** -0.5)
        if key_mask is not None:
            scores = scores.masked_fill(~key_mask, float("-inf"))
        weights = torch.softmax(scores, dim=-1, dtype=torch.float32).to(v.dtype)
        if not (self.training and self.attn_dropout):
            return weights @ v
        if weights.device.type != "cpu" or weights.dtype not in _LANES:
            return F.dropout(weights, self.attn_dropout) @ v
        # the cheaper CPU mask (keep_mask), its 1 / keep scaling applied to the (smaller) output
        keep, prob = keep_mask(weights.shape, self.attn_dropout, weights.dtype, weights.device)
        return ((weights * keep) @ v).mul_(1.0 / prob)


class TransformerBlock(nn.Module):
    """A post-norm Transformer block ("standard layer normalization", supplement), optionally
    conditioned on a global vector (the decoder's z, see the module docstring)."""

    def __init__(self, d_model: int, n_heads: int, dim_ff: int, dropout: float,
                 d_cond: int | None = None, attn_dropout: float = 0.0):
        super().__init__()
        self.attn = SelfAttention(d_model, n_heads, attn_dropout)
        self.norm_attn = nn.LayerNorm(d_model)
        self.cond = None if d_cond is None else nn.Linear(d_cond, d_model)
        self.norm_cond = None if d_cond is None else nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, dim_ff), nn.ReLU(), Dropout(dropout),
                                nn.Linear(dim_ff, d_model))
        self.norm_ff = nn.LayerNorm(d_model)
        self.drop = Dropout(dropout)

    def forward(self, x: torch.Tensor, groups: LengthGroups | None = None,
                cond: torch.Tensor | None = None, keep: Packing | None = None) -> torch.Tensor:
        """x (B, L, d) or packed (T, d); cond (B, d_cond) -> the shape of x.

        x may be (1, L, d) with cond (B, d_cond): the decoder's first block, whose input (the
        learned queries) is the same for every model -- its attention runs once, not B times.
        ``keep``: return only these rows, packed (T, d). Everything after the attention works
        row by row, so the rows nobody reads need not go through it.
        """
        a = self.attn(x, groups)
        shared = cond is not None and x.shape[0] != cond.shape[0]
        if shared and keep is None and not (self.training and self.drop.p):
            # without dropout the rows stay the same for every model until z is added:
            # one norm of (1, L, d), broadcast by the conditioning
            x = self.norm_attn(x + a)
            x = self.norm_cond(x + self.drop(self.cond(cond))[:, None, :])
            return self.norm_ff(x + self.drop(self.ff(x)))
        if shared:
            x, a = (t.expand(cond.shape[0], -1, -1) for t in (x, a))
        if keep is not None:
            x, a = keep.unpad(x), keep.unpad(a)
        x = self.norm_attn(x + self.drop(a))
        if self.cond is not None:
            c = self.cond(cond)
            c = c[keep.batch_index] if keep is not None else c[:, None, :]
            x = self.norm_cond(x + self.drop(c))
        return self.norm_ff(x + self.drop(self.ff(x)))


class CADNetwork(nn.Module):
    """What every autoencoder network of this package shares: the heads, decoding and
    prediction. A subclass builds ``command_head`` (d -> n_commands) and ``args_head``
    (d -> n_args * n_out), sets ``config`` (its constructor's arguments, ``arch`` among them),
    ``n_args``, ``max_len``, ``quantized``, ``n_arg_classes``, ``discrete_args``,
    ``n_discrete_classes`` and ``n_out``, and implements ``encode(command, args) -> z`` and
    ``decode_hidden(z, rows=None) -> hidden``.
    """

    arch = ""                       # the name of the architecture (config["arch"])
    command_head: nn.Linear
    args_head: nn.Linear

    @classmethod
    def from_representation(cls, representation, **kwargs) -> "CADNetwork":
        """Size the network for a representation (a name or a ``data.variants`` object):
        its n_args, whether it is quantised, its discrete parameters."""
        if isinstance(representation, str):
            from ..data.variants import get_representation
            representation = get_representation(representation)
        return cls(n_args=representation.n_args, quantized=representation.quantized,
                   discrete_args=tuple(representation.discrete_args), **kwargs)

    def encode(self, command: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def decode_hidden(self, z: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    # --- heads -----------------------------------------------------------------------
    def command_logits(self, hidden: torch.Tensor) -> torch.Tensor:
        """(..., d) -> (..., n_commands)."""
        return self.command_head(hidden)

    def args_logits(self, hidden: torch.Tensor, arg_mask: torch.Tensor | None = None,
                    reduce=None) -> torch.Tensor:
        """The parameter head.

        hidden (..., d) -> (..., n, n_out); or, given arg_mask (..., n) bool, only the masked
        entries in row-major order (``out[arg_mask]`` of the full result) as (K, n_out).
        The masked form computes K rows of logits instead of B*L*n -- about 20x less work for
        the loss, which only reads used parameters. ``reduce`` (masked form only): a function
        of the (k, n_out) logits applied before they are put in order (the argmax of a
        prediction: K indices are reordered instead of K x 257 logits).
        """
        if arg_mask is None:
            return self.args_head(hidden).unflatten(-1, (self.n_args, self.n_out))
        # Rows of one command use the same parameters: one matmul per distinct mask pattern
        # (<= 6, one per command type) with those parameters' head weights, instead of one
        # gather + matmul per parameter (16).
        rows_mask = arg_mask.reshape(-1, self.n_args)
        flat_hidden = hidden.reshape(-1, hidden.shape[-1])
        bits = torch.tensor([1 << j for j in range(self.n_args)], device=hidden.device)
        codes = (rows_mask.long() * bits).sum(-1)
        weight = self.args_head.weight.view(self.n_args, self.n_out, -1)
        bias = self.args_head.bias.view(self.n_args, self.n_out)
        positions = torch.arange(rows_mask.numel(), device=hidden.device).view(rows_mask.shape)
        parts, flat_index = [], []
        for code in torch.unique(codes).tolist():
            if code == 0:
                continue
            rows = (codes == code).nonzero().squeeze(1)
            params = torch.tensor([j for j in range(self.n_args) if code >> j & 1],
                                  device=hidden.device)
            w = weight.index_select(0, params).flatten(0, 1)          # (k * n_out, d)
            b = bias.index_select(0, params).flatten()
            out = F.linear(flat_hidden.index_select(0, rows), w, b)    # (R, k * n_out)
            out = out.reshape(-1, self.n_out)
            parts.append(out if reduce is None else reduce(out))
            flat_index.append(positions.index_select(0, rows).index_select(1, params).flatten())
        if not parts:
            empty = hidden.new_zeros(0, self.n_out)
            return empty if reduce is None else reduce(empty)
        order = torch.argsort(torch.cat(flat_index))
        return torch.cat(parts)[order]

    def decode(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z (B, d_z) -> (command logits (B, L, 6), parameter output (B, L, n, n_out))."""
        hidden = self.decode_hidden(z)
        return self.command_logits(hidden), self.args_logits(hidden)

    def forward(self, command: torch.Tensor, args: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reconstruct: (command (B, L), args (B, L, n)) -> ``decode(encode(...))``."""
        return self.decode(self.encode(command, args))

    # --- prediction ------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, z: torch.Tensor, cmd_args_mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Decode z into the representation's arrays by argmax.

        cmd_args_mask (n_commands, n) bool: the parameters each command uses.
        Returns command (B, L) int64 and args (B, L, n): int64 classes minus 1 (so -1 =
        unused), or for regression float32 values with the discrete parameters' argmax;
        unused parameters of the predicted command are -1.
        """
        return self.predict_from_hidden(self.decode_hidden(z), cmd_args_mask)

    @torch.no_grad()
    def predict_from_hidden(self, hidden: torch.Tensor, cmd_args_mask: torch.Tensor,
                            command: torch.Tensor | None = None
                            ) -> tuple[torch.Tensor, torch.Tensor]:
        """``predict`` from ``decode_hidden(z)`` (B, L, d). Only the parameters that the
        predicted commands use are computed. ``command`` (B, L): the rows' commands chosen
        otherwise (e.g. :func:`~deepcad_lit.models.validity.rules_commands`); None: the
        argmax."""
        if command is None:
            command = self.command_logits(hidden).argmax(-1)
        used = cmd_args_mask.to(hidden.device)[command]
        if self.quantized:     # max(-1).indices: argmax's first maximum, ~2x faster on CPU
            best = self.args_logits(hidden, used, reduce=lambda t: t.max(-1).indices)
            args = torch.full(used.shape, macro.PAD_VAL, dtype=torch.long, device=hidden.device)
            args[used] = best - 1
            return command, args
        out = self.args_logits(hidden, used)
        values = out[:, 0].float()
        discrete = torch.zeros(self.n_args, dtype=torch.bool, device=hidden.device)
        discrete[list(self.discrete_args)] = True
        is_discrete = discrete.expand_as(used)[used]
        values[is_discrete] = out[is_discrete, 1:].argmax(-1).float()
        args = torch.full(used.shape, float(macro.PAD_VAL), dtype=torch.float32,
                          device=hidden.device)
        args[used] = values
        return command, args


class CADTransformer(CADNetwork):
    """The autoencoder as the paper describes it (``arch="paper"``): (command (B, L), args
    (B, L, n)) -> z (B, d_z) -> logits. The release's network is ``models.release``.

    Args:
        n_args: parameters per row; from the representation (16 for the release vector).
        d_model, n_heads, n_layers_enc, n_layers_dec, dim_ff, dropout: Transformer sizes.
        d_z: latent size.
        arg_embed_dim: size of one parameter's embedding (paper 256, release 64).
        n_commands, max_len, n_arg_classes: the format (6, 60, 257).
        quantized: False for the regression representation (Alt-Regr).
        discrete_args: indices of the discrete parameters (regression only: they keep a
            classification head).
        n_discrete_classes: classes of a discrete parameter (regression only).
        attn_dropout: dropout on the attention weights (see ``SelfAttention``).
    """

    arch = "paper"

    def __init__(self, n_args: int = macro.N_ARGS, d_model: int = 256, n_heads: int = 8,
                 n_layers_enc: int = 4, n_layers_dec: int = 4, dim_ff: int = 512,
                 dropout: float = 0.1, d_z: int = 256, arg_embed_dim: int = 256,
                 n_commands: int = macro.N_COMMANDS, max_len: int = macro.MAX_TOTAL_LEN,
                 n_arg_classes: int = macro.ARGS_N_CLASSES, quantized: bool = True,
                 discrete_args: tuple[int, ...] | list[int] = (),
                 n_discrete_classes: int = N_DISCRETE_CLASSES, attn_dropout: float = 0.0,
                 arg_embed_init: str = "normal"):
        super().__init__()
        # the constructor's arguments: enough to rebuild this network (a checkpoint keeps them)
        self.config = dict(
            arch=self.arch, n_args=n_args, d_model=d_model, n_heads=n_heads,
            n_layers_enc=n_layers_enc, n_layers_dec=n_layers_dec, dim_ff=dim_ff, dropout=dropout, d_z=d_z,
            arg_embed_dim=arg_embed_dim, n_commands=n_commands, max_len=max_len,
            n_arg_classes=n_arg_classes, quantized=quantized,
            discrete_args=[int(i) for i in discrete_args],
            n_discrete_classes=n_discrete_classes, attn_dropout=attn_dropout,
            arg_embed_init=arg_embed_init)
        self.n_args, self.max_len, self.quantized = n_args, max_len, quantized
        self.n_arg_classes = n_arg_classes
        self.discrete_args = tuple(int(i) for i in discrete_args)
        self.n_discrete_classes = n_discrete_classes
        self.embedding = CommandEmbedding(n_args, d_model, arg_embed_dim, n_commands, max_len,
                                          n_arg_classes, quantized, dropout,
                                          arg_init=arg_embed_init)
        self.encoder = nn.ModuleList(
            TransformerBlock(d_model, n_heads, dim_ff, dropout, attn_dropout=attn_dropout)
            for _ in range(n_layers_enc))
        self.bottleneck = nn.Linear(d_model, d_z)
        self.decoder_queries = nn.Parameter(torch.randn(max_len, d_model))
        self.decoder = nn.ModuleList(
            TransformerBlock(d_model, n_heads, dim_ff, dropout, d_cond=d_z,
                             attn_dropout=attn_dropout)
            for _ in range(n_layers_dec))
        self.command_head = nn.Linear(d_model, n_commands)
        self.n_out = n_arg_classes if quantized else 1 + n_discrete_classes
        self.args_head = nn.Linear(d_model, n_args * self.n_out)

    # --- encoder ---------------------------------------------------------------------
    def encode(self, command: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """command (B, L) int, args (B, L, n) (int levels, or float for regression) -> z (B, d_z).

        Only the non-padding rows are embedded and encoded (packed, see ``LengthGroups``):
        padding rows are masked out of attention and of the mean, so they would change
        nothing. Attention pads each group of models of similar length (16 models a group,
        at most 8 groups) to that group's longest model.
        """
        mask = valid_rows(command)
        groups = LengthGroups(mask, n_groups=min(8, max(1, len(command) // 16)))
        positions = groups.index % command.shape[1]
        x = self.embedding(command.flatten()[groups.index],
                           args.reshape(-1, args.shape[-1])[groups.index], positions)
        for block in self.encoder:
            x = block(x, groups)
        return torch.tanh(self.bottleneck(groups.mean(x)))

    # --- decoder ---------------------------------------------------------------------
    def decode_hidden(self, z: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, d_z) -> the last decoder block's output (B, L, d); given rows (B, L) bool,
        only those rows, packed (T, d) in row-major order (``out[rows]`` of the full result):
        training reads only the rows the loss scores, and the last block's work after its
        attention is row by row."""
        x = self.decoder_queries.unsqueeze(0)        # (1, L, d): expanded by the first block
        last = len(self.decoder) - 1
        keep = None if rows is None else Packing(rows)
        for i, block in enumerate(self.decoder):
            x = block(x, cond=z, keep=keep if i == last else None)
        return x
