"""The math of every metric, as plain functions of tensors (the classes call these).

Two families (format.md section 5):

- **Command accuracies** on (B, T, 1 + n_args) integer vectors (the release's (B, 60, 17)):
  :func:`command_accuracy`, :func:`parameter_accuracy` and their per-model forms.
- **Point-cloud metrics** on (B, N, 3) float clouds: :func:`chamfer_distance` (paired),
  :func:`pairwise_chamfer` (two sets, the hot path of COV / MMD), :func:`coverage`,
  :func:`minimum_matching_distance`, :func:`jensen_shannon_divergence`,
  :func:`normalize_clouds`, and the summaries :func:`trimmed_mean`, :func:`chamfer_summary`,
  :func:`invalid_ratio`, and over all models (an invalid one included): :func:`median_all`,
  :func:`close_share` (:func:`chamfer_over_all`: both).

Every function returns fractions and distances unscaled (tables print ACC x 100, CD x 10^3,
COV x 100, MMD and JSD x 10^2) and works on the device of its inputs (CPU or CUDA).

Numerics of the Chamfer distances: nearest neighbours come from the expansion
``|a|^2 + |b|^2 - 2 a.b`` in the inputs' precision (float32 for float32 clouds;
float16/bfloat16 are computed in float32; float64 in float64), clamped at 0, and the per-point
minima are averaged in float64. Two implementations (``backend``, :data:`BACKENDS`): torch
(one small matrix product per block, then ``amin`` both ways; any device) and, for float32
CPU clouds, loops compiled by numba (:mod:`._kernel`, ~5x faster, no C compiler needed) that
evaluate the same expansion in registers; :func:`chamfer_backend` says which one ``"auto"``
takes. Clouds far from the origin are first shifted to their common
bounding-box centre (the expansion loses digits in proportion to |p|^2 / d^2).

Accuracy, float32, against a float64 brute force, clouds in [-1, 1]^3 (2,000 points): the
error is *absolute*, ~1e-8 typical and below 1e-7 measured on every pair (uniform clouds and
surface samples of boxes); relative that is ~2e-7 typical, up to ~2e-6 for close pairs. The
tests assert an absolute 1e-6 -- the last digit the tables print (CD x 10^3 to 3 decimals).
A cloud against itself gives ~1e-8, not exactly 0. Exact recomputation on the selected
neighbours would need the arg-minima, ~10x slower than ``amin`` in torch and ~1.7x in the
kernel, so it is not done.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import Tensor

from deepcad_lit.cad import macro

from . import _kernel

__all__ = [
    "sequence_rows", "command_accuracy_per_model", "command_accuracy",
    "parameter_accuracy_counts", "parameter_accuracy_per_model", "parameter_accuracy",
    "nearest_squared_distances", "chamfer_distance", "pairwise_chamfer", "chamfer_backend",
    "trimmed_mean",
    "median", "chamfer_summary", "median_all", "is_close", "close_share", "chamfer_over_all",
    "CLOSE_CD", "invalid_ratio", "normalize_clouds", "coverage",
    "minimum_matching_distance", "coverage_and_mmd", "point_occupancy",
    "jensen_shannon_divergence", "jensen_shannon_divergence_from_counts",
]

#: The release's eta: a continuous parameter is right when ``|q_pred - q_gt| < 3`` levels.
DEFAULT_TOLERANCE = 3
#: Points per axis of the JSD grid, at linspace(-1, 1, 28) (format.md section 5).
JSD_RESOLUTION = 28


# ======================================================================================
# Command and parameter accuracy
# ======================================================================================

def _as_vectors(vectors: Tensor, name: str) -> Tensor:
    vectors = torch.as_tensor(vectors)
    if vectors.ndim != 3 or vectors.shape[-1] < 1:
        raise ValueError(f"{name}: expected (B, T, 1 + n_args) vectors, got shape "
                         f"{tuple(vectors.shape)}")
    if vectors.is_floating_point():
        return vectors.to(torch.float64)
    if vectors.dtype == torch.bool or vectors.is_complex():
        raise ValueError(f"{name}: expected an integer (or float) tensor, got {vectors.dtype}")
    return vectors.to(torch.int64)


def _cut_to(pred: Tensor, n_rows: int) -> Tensor:
    """The prediction cut, or padded with EOS rows, to ``n_rows`` rows."""
    if pred.shape[1] >= n_rows:
        return pred[:, :n_rows]
    pad = torch.full((pred.shape[0], n_rows - pred.shape[1], pred.shape[2]), macro.PAD_VAL,
                     dtype=pred.dtype, device=pred.device)
    pad[..., 0] = macro.EOS_IDX
    return torch.cat([pred, pad], dim=1)


def _pair(pred_vectors: Tensor, gt_vectors: Tensor) -> tuple[Tensor, Tensor]:
    gt = _as_vectors(gt_vectors, "gt_vectors")
    pred = _as_vectors(pred_vectors, "pred_vectors").to(gt.device)
    if pred.shape[0] != gt.shape[0] or pred.shape[2] != gt.shape[2]:
        raise ValueError(f"pred_vectors {tuple(pred.shape)} and gt_vectors {tuple(gt.shape)} "
                         "differ in batch size or columns")
    if pred.dtype != gt.dtype:
        pred, gt = pred.to(torch.float64), gt.to(torch.float64)
    return _cut_to(pred, gt.shape[1]), gt


def sequence_rows(commands: Tensor) -> Tensor:
    """Rows before the first EOS: (B, T) command indices -> (B, T) bool.

    >>> sequence_rows(torch.tensor([[4, 0, 5, 3, 3], [3, 3, 3, 3, 3]]))
    tensor([[ True,  True,  True, False, False],
            [False, False, False, False, False]])
    """
    return (commands == macro.EOS_IDX).cumsum(dim=1) == 0


def _fraction(hits: Tensor, total: Tensor) -> Tensor:
    """hits / total per model, float64, nan where there is nothing to score."""
    total = total.to(torch.float64)
    return torch.where(total > 0, hits.to(torch.float64) / total.clamp_min(1), torch.nan)


def command_accuracy_per_model(pred_vectors: Tensor, gt_vectors: Tensor) -> Tensor:
    """ACC_cmd of each model: (B, T', C), (B, T, C) -> (B,) float64 fractions in [0, 1].

    The share of the ground truth's rows before its first EOS whose command the prediction
    matches (the prediction is cut to the ground truth's T rows, or padded with EOS rows).
    A model whose ground truth starts with EOS has nothing to score: nan.

    >>> gt = torch.tensor([[[4] + [-1] * 16, [0] + [-1] * 16, [3] + [-1] * 16]])
    >>> pred = gt.clone(); pred[0, 1, 0] = 1          # Arc instead of Line
    >>> command_accuracy_per_model(pred, gt)
    tensor([0.5000], dtype=torch.float64)
    """
    pred, gt = _pair(pred_vectors, gt_vectors)
    rows = sequence_rows(gt[..., 0])
    hits = ((pred[..., 0] == gt[..., 0]) & rows).sum(dim=1)
    return _fraction(hits, rows.sum(dim=1))


def command_accuracy(pred_vectors: Tensor, gt_vectors: Tensor) -> Tensor:
    """ACC_cmd: the mean over models of :func:`command_accuracy_per_model` (scalar float64,
    a fraction in [0, 1]; models with nothing to score are left out; nan if none is left).

    >>> gt = torch.tensor([[[4] + [-1] * 16, [0] + [-1] * 16, [3] + [-1] * 16]] * 2)
    >>> pred = gt.clone(); pred[0, 1, 0] = 1
    >>> command_accuracy(pred, gt)
    tensor(0.7500, dtype=torch.float64)
    """
    return command_accuracy_per_model(pred_vectors, gt_vectors).nanmean()


def _layout(n_args: int, cmd_args_mask, discrete_args, device) -> tuple[Tensor, Tensor]:
    mask = torch.as_tensor(macro.CMD_ARGS_MASK if cmd_args_mask is None else cmd_args_mask,
                           dtype=torch.bool, device=device)
    if mask.ndim != 2 or mask.shape[1] != n_args:
        raise ValueError(f"cmd_args_mask of shape {tuple(mask.shape)} does not fit vectors "
                         f"with {n_args} parameters")
    discrete = torch.zeros(n_args, dtype=torch.bool, device=device)
    indices = list(macro.DISCRETE_ARGS if discrete_args is None else discrete_args)
    if any(not 0 <= int(i) < n_args for i in indices):
        raise ValueError(f"discrete_args {indices} out of range for {n_args} parameters")
    discrete[[int(i) for i in indices]] = True
    return mask, discrete


def parameter_accuracy_counts(pred_vectors: Tensor, gt_vectors: Tensor,
                              tolerance: float = DEFAULT_TOLERANCE,
                              cmd_args_mask=None, discrete_args: Sequence[int] | None = None,
                              ) -> tuple[Tensor, Tensor]:
    """The parameters each model gets right, and the parameters it is scored on.

    Scored: the rows before the ground truth's first EOS whose command the prediction
    matches, SOL and EOS rows excluded, and in them the parameters that the ground truth's
    command uses (``cmd_args_mask[command]``, default ``macro.CMD_ARGS_MASK``). Right: a
    continuous parameter within ``|q_pred - q_gt| < tolerance`` levels, a discrete one
    (``discrete_args``, default ``macro.DISCRETE_ARGS``: f, b, u) equal.

    Args:
        pred_vectors: (B, T', 1 + n_args) predictions (cut or EOS-padded to T rows).
        gt_vectors: (B, T, 1 + n_args) ground truth, EOS-padded.
        tolerance: eta, in quantisation levels (the release's 3).
        cmd_args_mask: (n_commands, n_args) bool, for another representation's layout.
        discrete_args: indices (among the n_args parameters) scored by exact match.

    Returns:
        ``(hits, scored)``, both (B,) int64.

    >>> row = lambda cmd, **kw: [cmd] + [kw.get(n, -1) for n in macro.PARAM_NAMES]
    >>> gt = torch.tensor([[row(4), row(0, x=10, y=20), row(3)]])
    >>> pred = torch.tensor([[row(4), row(0, x=12, y=23), row(3)]])
    >>> parameter_accuracy_counts(pred, gt)          # x off by 2: right; y off by 3: wrong
    (tensor([1]), tensor([2]))
    """
    pred, gt = _pair(pred_vectors, gt_vectors)
    mask, discrete = _layout(gt.shape[2] - 1, cmd_args_mask, discrete_args, gt.device)
    gt_cmd, pred_cmd = gt[..., 0], pred[..., 0]
    rows = sequence_rows(gt_cmd)
    bad = rows & ((gt_cmd < 0) | (gt_cmd >= mask.shape[0]) | (gt_cmd != gt_cmd.round()))
    if bad.any():
        model = int(bad.any(dim=1).nonzero()[0, 0])
        raise ValueError(f"gt_vectors: model {model} has a command outside 0..{mask.shape[0] - 1}")
    scored_rows = (rows & (pred_cmd == gt_cmd) & (gt_cmd != macro.SOL_IDX)
                   & (gt_cmd != macro.EOS_IDX))
    used = mask[gt_cmd.clamp(0, mask.shape[0] - 1).long()] & scored_rows[..., None]
    pred_args, gt_args = pred[..., 1:], gt[..., 1:]
    right = torch.where(discrete, pred_args == gt_args, (pred_args - gt_args).abs() < tolerance)
    return (right & used).sum(dim=(1, 2)), used.sum(dim=(1, 2))


def parameter_accuracy_per_model(pred_vectors: Tensor, gt_vectors: Tensor,
                                 tolerance: float = DEFAULT_TOLERANCE, cmd_args_mask=None,
                                 discrete_args: Sequence[int] | None = None) -> Tensor:
    """ACC_param of each model: (B,) float64 fractions in [0, 1], nan where nothing is scored
    (see :func:`parameter_accuracy_counts` for what is scored).

    >>> row = lambda cmd, **kw: [cmd] + [kw.get(n, -1) for n in macro.PARAM_NAMES]
    >>> gt = torch.tensor([[row(4), row(1, x=9, y=9, alpha=40, f=1), row(3)]])
    >>> pred = torch.tensor([[row(4), row(1, x=9, y=9, alpha=41, f=0), row(3)]])
    >>> parameter_accuracy_per_model(pred, gt)       # f is discrete: 1 != 0 is wrong
    tensor([0.7500], dtype=torch.float64)
    """
    hits, scored = parameter_accuracy_counts(pred_vectors, gt_vectors, tolerance,
                                             cmd_args_mask, discrete_args)
    return _fraction(hits, scored)


def parameter_accuracy(pred_vectors: Tensor, gt_vectors: Tensor,
                       tolerance: float = DEFAULT_TOLERANCE, cmd_args_mask=None,
                       discrete_args: Sequence[int] | None = None) -> Tensor:
    """ACC_param: the mean over models of :func:`parameter_accuracy_per_model` (scalar
    float64 fraction; models with nothing to score are left out; nan if none is left).

    >>> row = lambda cmd, **kw: [cmd] + [kw.get(n, -1) for n in macro.PARAM_NAMES]
    >>> gt = torch.tensor([[row(4), row(2, x=5, y=5, r=7), row(3)],
    ...                    [row(4), row(2, x=5, y=5, r=7), row(3)]])
    >>> pred = torch.tensor([[row(4), row(2, x=5, y=5, r=7), row(3)],
    ...                      [row(4), row(0, x=5, y=5), row(3)]])   # wrong command: not scored
    >>> parameter_accuracy(pred, gt)
    tensor(1., dtype=torch.float64)
    """
    return parameter_accuracy_per_model(pred_vectors, gt_vectors, tolerance, cmd_args_mask,
                                        discrete_args).nanmean()


# ======================================================================================
# Chamfer distance
# ======================================================================================

#: ``backend`` of the Chamfer functions: ``"auto"`` uses the numba kernel (:mod:`._kernel`)
#: for float32 CPU clouds where it loads, else torch; ``"torch"`` always torch; ``"numba"``
#: the kernel or an error (``"native"``: the same, its former name).
BACKENDS = ("auto", "torch", "numba", "native")

# Entries of one block of the distance matrix (torch path): on CPU ~1 MiB of float32, so
# that the product, both minima and the running minimum run in cache; on a GPU enough to
# fill it.
_CPU_BLOCK_ENTRIES = 1 << 18
_CUDA_BLOCK_ENTRIES = 1 << 26
# Rows of one A cloud per CPU block: enough that the running column minimum (one pass over a
# block's columns) costs little against the block itself.
_CPU_BLOCK_ROWS = 64
# Pairs packed at once by one thread of the kernel's paired distance (~64 KiB a pair of
# 2,000-point clouds).
_KERNEL_PAIRS = 256


def _as_clouds(clouds: Tensor, name: str) -> Tensor:
    clouds = torch.as_tensor(clouds)
    if clouds.ndim != 3 or clouds.shape[-1] != 3:
        raise ValueError(f"{name}: expected (B, N, 3) point clouds, got shape "
                         f"{tuple(clouds.shape)}")
    if not clouds.is_floating_point() or clouds.dtype in (torch.float16, torch.bfloat16):
        clouds = clouds.to(torch.float32)
    return clouds


def _check_pair(a: Tensor, b: Tensor, names: tuple[str, str]) -> tuple[Tensor, Tensor]:
    a, b = _as_clouds(a, names[0]), _as_clouds(b, names[1])
    if a.device != b.device:
        raise ValueError(f"{names[0]} is on {a.device}, {names[1]} on {b.device}")
    dtype = torch.promote_types(a.dtype, b.dtype)
    a, b = a.to(dtype), b.to(dtype)
    if a.shape[0] and b.shape[0]:
        if a.shape[1] == 0 or b.shape[1] == 0:
            raise ValueError(f"clouds without points: {names[0]} {tuple(a.shape)}, "
                             f"{names[1]} {tuple(b.shape)}")
        for name, x in zip(names, (a, b)):
            finite = torch.isfinite(x).flatten(1).all(dim=1)
            if not bool(finite.all()):
                first = int((~finite).nonzero()[0, 0])
                raise ValueError(f"{name}: cloud {first} has non-finite coordinates")
    return a, b


def _numba_kernel(x: Tensor, backend: str):
    """The numba kernel if ``backend`` and the clouds allow it, else None (torch path)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "torch":
        return None
    fits = x.device.type == "cpu" and x.dtype == torch.float32
    lib = _kernel.load() if fits else None
    if backend != "auto" and lib is None:
        if not fits:
            raise RuntimeError(f"{_kernel.NAME} Chamfer kernel: float32 CPU clouds only, got "
                               f"{x.dtype} on {x.device}")
        raise RuntimeError(f"{_kernel.NAME} Chamfer kernel unavailable: "
                           f"{_kernel.unavailable_reason}")
    return lib


def chamfer_backend(device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32,
                    ) -> str:
    """The path ``backend="auto"`` takes for clouds of this device and dtype: ``"numba"``
    (the compiled CPU kernel; float32 CPU clouds where it loads) or ``"torch"``. Loads the
    kernel on first use; where it does not load, ``deepcad_lit.metrics._kernel.
    unavailable_reason`` says why.

    >>> chamfer_backend("cpu", torch.float64)
    'torch'
    """
    if torch.device(device).type == "cpu" and dtype == torch.float32 and _kernel.load():
        return _kernel.NAME
    return "torch"


def _block_entries(device: torch.device, block_entries: int | None) -> int:
    if block_entries is not None:
        return max(1, int(block_entries))
    return _CUDA_BLOCK_ENTRIES if device.type == "cuda" else _CPU_BLOCK_ENTRIES


def _stable_shift(lo: Tensor, hi: Tensor) -> Tensor:
    """A translation for points whose bounding box is ``[lo, hi]`` (..., 3): the box centre
    on the axes where the origin lies outside the box, else 0. The expansion
    ``|a|^2 + |b|^2 - 2 a.b`` loses digits in proportion to |p|^2 / d^2; this keeps |p| at
    the scale of the clouds' extent, and leaves well-placed clouds untouched."""
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    return torch.where(centre.abs() > half, centre, torch.zeros_like(centre))


def _tile_shift(a: Tensor, b: Tensor) -> Tensor:
    """:func:`_stable_shift` of all points of two sets of clouds: (3,)."""
    return _stable_shift(torch.minimum(a.amin(dim=(0, 1)), b.amin(dim=(0, 1))),
                         torch.maximum(a.amax(dim=(0, 1)), b.amax(dim=(0, 1))))


def _pair_shift(a: Tensor, b: Tensor) -> Tensor:
    """:func:`_stable_shift` of each pair of clouds: (P, 1, 3)."""
    return _stable_shift(torch.minimum(a.amin(dim=1), b.amin(dim=1)),
                         torch.maximum(a.amax(dim=1), b.amax(dim=1))).unsqueeze(1)


def _rows_form(a: Tensor) -> Tensor:
    """(..., N, 3) -> (..., N, 5): [a, |a|^2, 1], the left factor of the expansion."""
    return torch.cat([a, (a * a).sum(-1, keepdim=True), torch.ones_like(a[..., :1])], dim=-1)


def _cols_form(b: Tensor) -> Tensor:
    """(..., M, 3) -> (..., M, 5): [-2 b, 1, |b|^2], so that rows . cols = |a - b|^2."""
    return torch.cat([-2 * b, torch.ones_like(b[..., :1]), (b * b).sum(-1, keepdim=True)],
                     dim=-1)


def nearest_squared_distances(a: Tensor, b: Tensor, block_entries: int | None = None,
                              ) -> tuple[Tensor, Tensor]:
    """Squared distance of every point to its nearest neighbour in the paired cloud (torch,
    any device).

    Args:
        a: (B, N, 3) clouds; b: (B, M, 3) clouds (pair i is ``a[i]``, ``b[i]``).
        block_entries: distance-matrix entries computed at once (memory bound; default
            tuned per device).

    Returns:
        ``(d_ab, d_ba)``: (B, N) and (B, M), float (the inputs' precision, >= float32).

    >>> a = torch.tensor([[[0., 0, 0], [1, 0, 0]]]); b = torch.tensor([[[0., 0, 2]]])
    >>> nearest_squared_distances(a, b)
    (tensor([[4., 5.]]), tensor([[4.]]))
    """
    a, b = _check_pair(a, b, ("a", "b"))
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"a and b hold {a.shape[0]} and {b.shape[0]} clouds")
    n_pairs, n, m = a.shape[0], a.shape[1], b.shape[1]
    d_ab = a.new_empty(n_pairs, n)
    d_ba = a.new_empty(n_pairs, m)
    if n_pairs == 0:
        return d_ab, d_ba
    entries = _block_entries(a.device, block_entries)
    rows = max(1, min(n, entries // m))
    pairs = max(1, min(n_pairs, entries // (rows * m)))
    for p0 in range(0, n_pairs, pairs):
        pa, pb = a[p0:p0 + pairs], b[p0:p0 + pairs]
        shift = _pair_shift(pa, pb)
        left = _rows_form(pa - shift)                               # (P, N, 5)
        right = _cols_form(pb - shift).transpose(1, 2)              # (P, 5, M)
        col_min = None
        for r0 in range(0, n, rows):
            block = torch.bmm(left[:, r0:r0 + rows], right)          # (P, r, M)
            d_ab[p0:p0 + pairs, r0:r0 + rows] = block.amin(dim=2)
            part = block.amin(dim=1)
            col_min = part if col_min is None else torch.minimum(col_min, part, out=col_min)
        d_ba[p0:p0 + pairs] = col_min
    return d_ab.clamp_min_(0), d_ba.clamp_min_(0)


def _threads() -> int:
    return max(1, torch.get_num_threads())


def chamfer_distance(a: Tensor, b: Tensor, block_entries: int | None = None,
                     backend: str = "auto") -> Tensor:
    """Chamfer distance of paired clouds: (B, N, 3), (B, M, 3) -> (B,).

    ``CD = mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2`` (squared distances, no
    centring, no scaling: format.md section 5).

    Args:
        a, b: the clouds (same device; CPU or CUDA).
        block_entries: torch path: distance-matrix entries computed at once.
        backend: one of :data:`BACKENDS`.

    >>> a = torch.tensor([[[0., 0, 0], [1, 0, 0]]]); b = torch.tensor([[[0., 0, 2]]])
    >>> chamfer_distance(a, b)                       # (4 + 5) / 2 + 4
    tensor([8.5000])
    """
    a, b = _check_pair(a, b, ("a", "b"))
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"a and b hold {a.shape[0]} and {b.shape[0]} clouds")
    lib = _numba_kernel(a, backend)
    if lib is None or a.shape[0] == 0:
        d_ab, d_ba = nearest_squared_distances(a, b, block_entries)
        return (d_ab.mean(dim=1, dtype=torch.float64)
                + d_ba.mean(dim=1, dtype=torch.float64)).to(d_ab.dtype)
    threads = _threads()
    # Each task packs only its own pairs, so memory stays bounded whatever B is.
    step = min(_KERNEL_PAIRS, -(-a.shape[0] // threads))

    def run(start: int) -> Tensor:
        pa, pb = a[start:start + step], b[start:start + step]
        shift = _pair_shift(pa, pb)
        return _kernel.cd_pairs(lib, _kernel.pack_rows(pa - shift),
                                _kernel.pack_cols(pb - shift))

    starts = list(range(0, a.shape[0], step))
    with ThreadPoolExecutor(min(threads, len(starts))) as pool:
        values = list(pool.map(run, starts))
    return torch.cat(values).to(a.dtype)


def _pairwise_tile(a: Tensor, b: Tensor, entries: int, rows_per_block: int) -> Tensor:
    """Torch path: CD of every pair of a tile: (ca, N, 3), (cb, M, 3) -> (ca, cb) float64."""
    ca, n = a.shape[:2]
    cb, m = b.shape[:2]
    shift = _tile_shift(a, b)
    left = _rows_form(a - shift)                                          # (ca, N, 5)
    right = _cols_form(b - shift).permute(2, 0, 1).reshape(5, cb * m)    # (5, cb*M)
    # One block: `rows` rows of each of `ga` A clouds against all points of `gb` B clouds.
    rows = max(1, min(n, rows_per_block, entries // m))
    groups = max(1, entries // (rows * m))
    ga = min(ca, groups)
    gb = min(cb, max(1, groups // ga))
    out = torch.empty(ca, cb, dtype=torch.float64, device=a.device)
    for i0 in range(0, ca, ga):
        la = left[i0:i0 + ga]
        na = la.shape[0]
        for j0 in range(0, cb, gb):
            rb = right[:, j0 * m:(j0 + gb) * m]
            nb = rb.shape[1] // m
            row_min = a.new_empty(na, n, nb)
            col_min = None
            for r0 in range(0, n, rows):
                lr = la[:, r0:r0 + rows]
                nr = lr.shape[1]
                block = torch.mm(lr.reshape(na * nr, 5), rb).view(na, nr, nb, m)
                row_min[:, r0:r0 + nr] = block.amin(dim=3)
                part = block.amin(dim=1)                                  # (na, nb, M)
                col_min = part if col_min is None else torch.minimum(col_min, part, out=col_min)
            out[i0:i0 + na, j0:j0 + nb] = (
                row_min.clamp_min_(0).mean(dim=1, dtype=torch.float64)
                + col_min.clamp_min_(0).mean(dim=2, dtype=torch.float64))
    return out


def _numba_tile(lib, a: Tensor, b: Tensor) -> Tensor:
    """Kernel path: CD of every pair of a tile: (ca, N, 3), (cb, M, 3) -> (ca, cb) float64."""
    shift = _tile_shift(a, b)
    return _kernel.cd_tile(lib, _kernel.pack_rows(a - shift), _kernel.pack_cols(b - shift))


def pairwise_chamfer(A: Tensor, B: Tensor, chunk: int = 64,
                     block_entries: int | None = None, backend: str = "auto") -> Tensor:
    """Chamfer distance of every cloud of ``A`` to every cloud of ``B``.

    The sets are processed in tiles of ``chunk`` x ``chunk`` clouds; on CPU the tiles run on
    ``torch.get_num_threads()`` threads (numba kernel) or torch's intra-op threads.

    Args:
        A: (n_a, N, 3) clouds; B: (n_b, M, 3) clouds (same device; CPU or CUDA).
        chunk: clouds of each set prepared at once (their packed forms: 16-20 bytes a point);
            with ``block_entries`` this bounds the working memory whatever the set sizes.
        block_entries: torch path: distance-matrix entries computed at once (default ~1 MiB
            on CPU, to stay in cache; 2^26 on CUDA).
        backend: one of :data:`BACKENDS`.

    Returns:
        (n_a, n_b) Chamfer distances (:func:`chamfer_distance` of each pair), in the inputs'
        float precision (>= float32).

    >>> A = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]]); B = torch.tensor([[[0., 0, 0]],
    ...                                                                   [[0., 2, 0]]])
    >>> pairwise_chamfer(A, B)
    tensor([[ 0.,  8.],
            [ 2., 10.]])
    """
    A, B = _check_pair(A, B, ("A", "B"))
    n_a, n_b = A.shape[0], B.shape[0]
    out = A.new_empty(n_a, n_b)
    if n_a == 0 or n_b == 0:
        return out
    chunk = max(1, int(chunk))
    lib = _numba_kernel(A, backend)
    if lib is None:
        entries = _block_entries(A.device, block_entries)
        rows = A.shape[1] if A.device.type == "cuda" else _CPU_BLOCK_ROWS
        for i0 in range(0, n_a, chunk):
            for j0 in range(0, n_b, chunk):
                out[i0:i0 + chunk, j0:j0 + chunk] = _pairwise_tile(
                    A[i0:i0 + chunk], B[j0:j0 + chunk], entries, rows)
        return out
    threads = _threads()
    # Small sets: smaller tiles, so that every thread has a few.
    while chunk > 1 and math.ceil(n_a / chunk) * math.ceil(n_b / chunk) < 4 * threads:
        chunk = (chunk + 1) // 2
    tiles = [(i0, j0) for i0 in range(0, n_a, chunk) for j0 in range(0, n_b, chunk)]

    def run(tile: tuple[int, int]) -> None:
        i0, j0 = tile
        out[i0:i0 + chunk, j0:j0 + chunk] = _numba_tile(lib, A[i0:i0 + chunk],
                                                         B[j0:j0 + chunk])

    with ThreadPoolExecutor(min(threads, len(tiles))) as pool:
        list(pool.map(run, tiles))
    return out


# ======================================================================================
# Summaries
# ======================================================================================

def median(values: Tensor) -> Tensor:
    """The median, numpy's convention (mean of the two middle values for an even count;
    ``torch.median`` would return the lower one). nan for no values.

    >>> median(torch.tensor([4., 1., 3., 2.]))
    tensor(2.5000)
    """
    values = torch.as_tensor(values).flatten()
    if values.numel() == 0:
        return values.new_tensor(torch.nan, dtype=torch.float64 if not values.is_floating_point()
                                 else values.dtype)
    ordered = values.sort().values
    k = ordered.numel()
    return (ordered[(k - 1) // 2] + ordered[k // 2]) / 2


def trimmed_mean(values: Tensor, proportion: float = 0.1) -> Tensor:
    """The mean after cutting ``int(proportion * n)`` values from *each* end of the sorted
    values: ``scipy.stats.trim_mean(x, proportion)`` (so 0.1 drops 10 % each side, 20 % in
    all, and cuts less when the count does not divide). nan for no values.

    >>> trimmed_mean(torch.arange(20.))             # drops 0, 1 and 18, 19
    tensor(9.5000)
    """
    if not 0 <= proportion < 0.5:
        raise ValueError(f"proportion must be in [0, 0.5), got {proportion}")
    values = torch.as_tensor(values).flatten()
    if values.numel() == 0:
        return values.new_tensor(torch.nan, dtype=torch.float64 if not values.is_floating_point()
                                 else values.dtype)
    cut = int(proportion * values.numel())
    return values.sort().values[cut:values.numel() - cut].mean()


def chamfer_summary(values: Tensor, proportion: float = 0.1) -> dict[str, Tensor]:
    """``{"median", "mean", "trimmed_mean"}`` of per-model Chamfer distances (unscaled),
    each a scalar tensor (nan for none).

    >>> chamfer_summary(torch.tensor([1., 2., 3., 10.]))
    {'median': tensor(2.5000), 'mean': tensor(4.), 'trimmed_mean': tensor(4.)}
    """
    values = torch.as_tensor(values).flatten()
    mean = values.mean() if values.numel() else median(values)
    return {"median": median(values), "mean": mean,
            "trimmed_mean": trimmed_mean(values, proportion)}


#: The Chamfer distance at or below which a reconstruction counts as close to its ground truth
#: (unscaled: the tables' 20 x 10^-3; :func:`close_share`).
CLOSE_CD = 20e-3


def _with_missing(values: Tensor, present: Tensor | None) -> tuple[Tensor, Tensor]:
    """(values as float, the mask of the missing ones: nan, or ``present`` False)."""
    values = torch.as_tensor(values).flatten()
    if not values.is_floating_point():
        values = values.to(torch.float64)
    missing = values.isnan()
    if present is not None:
        present = torch.as_tensor(present, device=values.device).flatten()
        if present.dtype != torch.bool or present.shape != values.shape:
            raise ValueError(f"present must be a bool tensor of shape {tuple(values.shape)}, "
                             f"got {present.dtype} of shape {tuple(present.shape)}")
        missing = missing | ~present
    return values, missing


def median_all(values: Tensor, present: Tensor | None = None) -> Tensor:
    """The median over *all* values, a missing one (nan, or ``present`` False) counted as
    +infinite: numpy's median of the values with each missing one replaced by +inf. So it is
    +inf exactly when half or more are missing (reporters write it as null), and nan for no
    values. (B,) -> scalar.

    The release's median CD is taken over the valid models only; over all models, an invalid
    reconstruction counts as the worst, so a model that builds more of the hard cases is not
    scored worse for it.

    >>> nan = float("nan")
    >>> median_all(torch.tensor([0.01, nan, 0.03, 0.02, nan]))     # 0.01, 0.02, 0.03, inf, inf
    tensor(0.0300)
    >>> median_all(torch.tensor([0.01, nan, 0.03, nan]))           # half missing
    tensor(inf)
    """
    values, missing = _with_missing(values, present)
    return median(torch.where(missing, torch.full_like(values, math.inf), values))


def is_close(distances: Tensor, present: Tensor | None = None, close: float = CLOSE_CD
             ) -> Tensor:
    """Which models are close to their ground truth: (B,) Chamfer distances (unscaled; nan,
    or ``present`` False, for a model without one) -> (B,) bool, ``distance <= close``; a
    model without a distance is not close.

    >>> is_close(torch.tensor([0.004, 0.02, 0.05, float("nan")]))
    tensor([ True,  True, False, False])
    """
    distances, missing = _with_missing(distances, present)
    return (distances <= close) & ~missing


def close_share(distances: Tensor, present: Tensor | None = None, close: float = CLOSE_CD
                ) -> Tensor:
    """The share of *all* models that are close to their ground truth (:func:`is_close`;
    a model without a distance counts as not close): (B,) -> scalar float64 fraction (nan for
    B = 0).

    >>> close_share(torch.tensor([0.004, 0.02, 0.05, float("nan")]))
    tensor(0.5000, dtype=torch.float64)
    """
    mask = is_close(distances, present, close)
    if mask.numel() == 0:
        return torch.tensor(torch.nan, dtype=torch.float64)
    return mask.sum().to(torch.float64) / mask.numel()


def chamfer_over_all(distances: Tensor, present: Tensor | None = None,
                     close: float = CLOSE_CD) -> dict[str, Tensor]:
    """The two Chamfer figures over all models (the test split, not only the valid ones):
    ``{"median_all": median_all(...), "close_share": close_share(...)}``, unscaled scalar
    tensors; ``distances`` (B,) per-model distances, nan (or ``present`` False) for a model
    without one (an invalid prediction).

    >>> nan = float("nan")
    >>> out = chamfer_over_all(torch.tensor([0.005, 0.015, 0.2, nan], dtype=torch.float64))
    >>> out["median_all"], out["close_share"]                  # (0.015 + 0.2) / 2; 2 of 4
    (tensor(0.1075, dtype=torch.float64), tensor(0.5000, dtype=torch.float64))
    """
    return {"median_all": median_all(distances, present),
            "close_share": close_share(distances, present, close)}


def invalid_ratio(valid: Tensor) -> Tensor:
    """The share of invalid predictions (no solid or no point cloud): (B,) bool -> scalar
    float64 fraction (nan for B = 0).

    >>> invalid_ratio(torch.tensor([True, False, True, True]))
    tensor(0.2500, dtype=torch.float64)
    """
    valid = torch.as_tensor(valid).flatten()
    if valid.numel() == 0:
        return torch.tensor(torch.nan, dtype=torch.float64)
    return (~valid.bool()).sum().to(torch.float64) / valid.numel()


# ======================================================================================
# Generation: COV, MMD, JSD
# ======================================================================================

def normalize_clouds(clouds: Tensor) -> Tensor:
    """Scale each cloud by 1 / max |coordinate| (its largest absolute coordinate, no
    centring): the release's preparation of both sets before COV, MMD and JSD (format.md
    section 5), so that every cloud touches the border of the [-1, 1] cube. A cloud of zeros
    is left as it is. (B, N, 3) -> (B, N, 3).

    >>> normalize_clouds(torch.tensor([[[0.5, -2., 1.], [0., 0., 0.]]]))
    tensor([[[ 0.2500, -1.0000,  0.5000],
             [ 0.0000,  0.0000,  0.0000]]])
    """
    clouds = _as_clouds(clouds, "clouds")
    if clouds.shape[0] == 0 or clouds.shape[1] == 0:
        return clouds.clone()
    scale = clouds.abs().amax(dim=(1, 2), keepdim=True)
    return clouds / torch.where(scale > 0, scale, torch.ones_like(scale))


def _generation_sets(generated: Tensor, reference: Tensor, normalize: bool
                     ) -> tuple[Tensor, Tensor]:
    generated, reference = _check_pair(generated, reference, ("generated", "reference"))
    if normalize:
        generated, reference = normalize_clouds(generated), normalize_clouds(reference)
    return generated, reference


def coverage_and_mmd(generated: Tensor, reference: Tensor, normalize: bool = True,
                     chunk: int = 64, distances: Tensor | None = None, backend: str = "auto"
                     ) -> tuple[Tensor, Tensor]:
    """COV and MMD from one pairwise Chamfer matrix (computed once for both).

    Args:
        generated: (G, N, 3) generated clouds; reference: (S, M, 3) reference clouds.
        normalize: scale each cloud by :func:`normalize_clouds` first (the release does).
        chunk, backend: passed to :func:`pairwise_chamfer`.
        distances: the (G, S) Chamfer matrix, if already computed (the clouds are then not
            read).

    Returns:
        ``(cov, mmd)`` scalar float64 tensors: COV = share of reference clouds that are the
        nearest reference (first one on ties) of at least one generated cloud; MMD = mean
        over reference clouds of the CD to their nearest generated cloud. nan where either set
        is empty.

    >>> gen = torch.tensor([[[0., 0, 0]], [[0.1, 0, 0]]])
    >>> ref = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]])
    >>> coverage_and_mmd(gen, ref, normalize=False)  # both nearest ref 0; ref 1: 2 * 0.9^2
    (tensor(0.5000, dtype=torch.float64), tensor(0.8100, dtype=torch.float64))
    """
    if distances is None:
        generated, reference = _generation_sets(generated, reference, normalize)
        distances = pairwise_chamfer(generated, reference, chunk=chunk, backend=backend)
    n_gen, n_ref = distances.shape
    if n_gen == 0 or n_ref == 0:
        nan = torch.tensor(torch.nan, dtype=torch.float64, device=distances.device)
        return nan, nan.clone()
    matched = distances.argmin(dim=1).unique()
    cov = torch.tensor(matched.numel() / n_ref, dtype=torch.float64, device=distances.device)
    mmd = distances.amin(dim=0).to(torch.float64).mean()
    return cov, mmd


def coverage(generated: Tensor, reference: Tensor, normalize: bool = True,
             chunk: int = 64, backend: str = "auto") -> Tensor:
    """COV: the share of reference clouds that are the nearest reference (by Chamfer
    distance) of at least one generated cloud. Scalar float64 fraction (tables: x 100).

    >>> gen = torch.tensor([[[0., 0, 0]], [[0.1, 0, 0]]])
    >>> ref = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]])
    >>> coverage(gen, ref, normalize=False)
    tensor(0.5000, dtype=torch.float64)
    """
    return coverage_and_mmd(generated, reference, normalize, chunk, backend=backend)[0]


def minimum_matching_distance(generated: Tensor, reference: Tensor, normalize: bool = True,
                              chunk: int = 64, backend: str = "auto") -> Tensor:
    """MMD: the mean over reference clouds of the Chamfer distance to their nearest generated
    cloud. Scalar float64, unscaled (tables: x 10^2).

    >>> gen = torch.tensor([[[0., 0, 0]], [[0.1, 0, 0]]])
    >>> ref = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]])
    >>> minimum_matching_distance(gen, ref, normalize=False)   # (0 + 2 * 0.9^2) / 2
    tensor(0.8100, dtype=torch.float64)
    """
    return coverage_and_mmd(generated, reference, normalize, chunk, backend=backend)[1]


def point_occupancy(clouds: Tensor, resolution: int = JSD_RESOLUTION) -> Tensor:
    """Points at each node of the release's JSD grid, summed over the clouds.

    The grid has ``resolution`` points per axis at ``linspace(-1, 1, resolution)`` (spacing
    2 / (resolution - 1); the outermost nodes lie on the faces of the cube), and each point
    counts at its nearest node (format.md section 5: the release's ``evaluate_gen_torch.py``,
    ``in_unit_sphere=False``). Nearest in 3-D is nearest on each axis: on an axis, node ``k``
    takes the coordinates with ``round((x + 1) * (resolution - 1) / 2) = k``; a coordinate
    outside [-1, 1] goes to the border node. (B, N, 3) -> (resolution^3,) int64, node
    ``(i, j, k)`` at index ``(i * r + j) * r + k``.

    >>> point_occupancy(torch.tensor([[[-1., -1, -1], [1., 1, 1], [5., -0.4, 0.6]]]), 2).tolist()
    [1, 0, 0, 0, 0, 1, 0, 1]
    """
    clouds = _as_clouds(clouds, "clouds")
    if resolution < 2:
        raise ValueError(f"resolution (grid points per axis) must be at least 2, "
                         f"got {resolution}")
    nodes = torch.round((clouds.reshape(-1, 3).to(torch.float64) + 1) * ((resolution - 1) / 2))
    nodes = nodes.clamp_(0, resolution - 1).long()
    flat = (nodes[:, 0] * resolution + nodes[:, 1]) * resolution + nodes[:, 2]
    return torch.bincount(flat, minlength=resolution ** 3)


def jensen_shannon_divergence_from_counts(counts_p: Tensor, counts_q: Tensor) -> Tensor:
    """JSD, base 2, of the two distributions that two count vectors describe: scalar float64
    in [0, 1] (``0 * log 0 = 0``; nan if either is all zeros).

    >>> jensen_shannon_divergence_from_counts(torch.tensor([1, 0]), torch.tensor([0, 3]))
    tensor(1., dtype=torch.float64)
    """
    p = torch.as_tensor(counts_p).to(torch.float64).flatten()
    q = torch.as_tensor(counts_q).to(torch.float64).flatten().to(p.device)
    if p.shape != q.shape:
        raise ValueError(f"count vectors differ in length: {p.numel()} and {q.numel()}")
    p, q = p / p.sum(), q / q.sum()
    mid = (p + q) / 2

    def kl(x: Tensor) -> Tensor:            # KL(x || mid), base 2, skipping x = 0
        return torch.where(x > 0, x * torch.log2(x / torch.where(x > 0, mid, 1.0)), 0.0).sum()

    return ((kl(p) + kl(q)) / 2).clamp_min(0)


def jensen_shannon_divergence(generated: Tensor, reference: Tensor, normalize: bool = True,
                              resolution: int = JSD_RESOLUTION) -> Tensor:
    """JSD (base 2) between the point distributions of two sets of clouds over the
    :func:`point_occupancy` grid (28^3 nodes on [-1, 1]^3, each point counted at its nearest
    node: the release's definition). Scalar float64 in [0, 1], unscaled (tables: x 10^2).

    >>> a = torch.tensor([[[-0.5, -0.5, -0.5]]]); b = torch.tensor([[[0.5, 0.5, 0.5]]])
    >>> jensen_shannon_divergence(a, b), jensen_shannon_divergence(a, a)
    (tensor(1., dtype=torch.float64), tensor(0., dtype=torch.float64))
    """
    generated, reference = _generation_sets(generated, reference, normalize)
    return jensen_shannon_divergence_from_counts(point_occupancy(generated, resolution),
                                                 point_occupancy(reference, resolution))
