"""The fast CPU path of the Chamfer distances (the hot path of COV / MMD): loops compiled by
numba (a dependency, so no C compiler is needed on the user's machine).

Why: on CPU the torch formulation (one small matrix product per block, then ``amin`` both
ways) is bound by writing and re-reading the distance matrix, ~1 ns an entry a core, i.e.
~250 pairs/s of 2,000-point clouds; the release's protocol is 9 million pairs. The kernel
(:mod:`._numba_chamfer`) keeps each distance in registers: it evaluates the same expansion
``|a|^2 + |b|^2 - 2 a.b`` (float32, fused multiply-adds) and takes both minima from it,
~5x faster on one core (``benchmarks/metrics.py`` measures it).

:func:`load` compiles it on first use (numba caches the machine code on disk, keyed by the
CPU, so later processes load it in a fraction of a second) and returns None -- the callers
then use the torch path, with the same results (see the tests) -- where numba cannot be
imported or compile, or where ``DEEPCAD_LIT_NATIVE=0`` forces torch;
:data:`unavailable_reason` says why.
"""

from __future__ import annotations

import importlib
from types import ModuleType

import torch
from torch import Tensor

from deepcad_lit.native import NativeKernel, import_kernel

#: The name of this path, as the benchmarks and ``chamfer_backend()`` report it.
NAME = "numba"

def _build() -> ModuleType:
    """The kernel, compiled (or loaded from the cache) for both entry points now, for the only
    argument types the callers pass, and checked on a tiny pair against its value."""
    kernel = import_kernel(lambda: importlib.import_module(f"{__package__}._numba_chamfer"))
    x = pack_rows(torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]]))
    y = pack_cols(torch.tensor([[[0.0, 0.0, 2.0]]]))
    pairs, tile = cd_pairs(kernel, x, y), cd_tile(kernel, x, y)
    if not (float(pairs[0]) == float(tile[0, 0]) == 8.5):      # (4 + 5) / 2 + 4
        raise RuntimeError(f"self-check failed: {float(pairs[0])} != 8.5")
    return kernel


KERNEL = NativeKernel(_build)
#: Why the kernel is not in use (None while it is, or before the first try).
unavailable_reason: str | None = None
#: Seconds the first :func:`load` of this process took to compile the kernel or to load it
#: from numba's cache (None before that, or where it failed).
load_seconds: float | None = None


def load() -> ModuleType | None:
    """The compiled kernel (a module with ``cd_tile`` and ``cd_pairs``), compiled or loaded
    from the cache on first use; None where it cannot be had (see :data:`unavailable_reason`).
    """
    global unavailable_reason, load_seconds
    kernel = KERNEL.get()
    unavailable_reason, load_seconds = KERNEL.reason, KERNEL.seconds
    return kernel


def describe() -> dict:
    """What the Chamfer functions' ``"auto"`` path is on float32 CPU clouds (loads the kernel
    on first use): ``path`` (``"numba"`` or ``"torch"``), and either ``reason`` (why not the
    kernel) or the numba version, ``load_s`` (:data:`load_seconds`), ``from_cache`` (whether
    numba loaded the machine code from its disk cache rather than compiling it) and
    ``cache_dir`` (None where nothing can be cached)."""
    kernel = load()
    if kernel is None:
        return {"path": "torch", "reason": unavailable_reason}
    import numba

    stats = [getattr(f, "stats", None) for f in (kernel.cd_tile, kernel.cd_pairs)]
    known = all(s is not None for s in stats)
    return {"path": NAME, "numba": numba.__version__, "load_s": load_seconds,
            "from_cache": (all(sum(s.cache_hits.values()) > 0 for s in stats) if known
                           else None),
            "cache_dir": (stats[0].cache_path if known and kernel.CACHING else None)}


def pack_rows(a: Tensor) -> Tensor:
    """(ca, N, 3) float32 -> (ca, 4, N): x, y, z, |p|^2 (the kernel's left clouds)."""
    return torch.cat([a, (a * a).sum(-1, keepdim=True)], dim=-1).transpose(1, 2).contiguous()


def pack_cols(b: Tensor) -> Tensor:
    """(cb, M, 3) float32 -> (cb, 4, M): -2x, -2y, -2z, |q|^2 (the kernel's right clouds)."""
    return torch.cat([-2 * b, (b * b).sum(-1, keepdim=True)], dim=-1).transpose(1, 2) \
        .contiguous()


def cd_tile(kernel: ModuleType, left: Tensor, right: Tensor) -> Tensor:
    """CD of every pair of a packed tile: ``left`` (ca, 4, N), ``right`` (cb, 4, M) ->
    (ca, cb) float64. Releases the GIL while it runs."""
    out = torch.empty(left.shape[0], right.shape[0], dtype=torch.float64)
    kernel.cd_tile(left.detach().numpy(), right.detach().numpy(), out.numpy())
    return out


def cd_pairs(kernel: ModuleType, left: Tensor, right: Tensor) -> Tensor:
    """CD of paired packed clouds: ``left`` (P, 4, N), ``right`` (P, 4, M) -> (P,) float64.
    Releases the GIL while it runs."""
    out = torch.empty(left.shape[0], dtype=torch.float64)
    kernel.cd_pairs(left.detach().numpy(), right.detach().numpy(), out.numpy())
    return out
