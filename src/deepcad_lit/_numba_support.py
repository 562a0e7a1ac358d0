"""What the numba-compiled loops of the package share (imported only by the kernel modules,
:mod:`deepcad_lit.metrics._numba_chamfer` and :mod:`deepcad_lit.models._numba_pointnet2`,
so that importing the package does not import numba).

- :func:`jit`: ``numba.njit(cache=True)`` with the package's options (``nogil``: threads run
  kernels in parallel; numpy's error model; no bounds checks), or without the disk cache
  where numba finds no writable cache directory (it raises at decoration then);
  :data:`CACHING` says which.
- :func:`fmin` / :func:`fmax`: the minimum / maximum of two floats of one type (float32 or
  float64) as ``llvm.minnum`` / ``llvm.maxnum`` with the no-NaN and no-signed-zero flags.
  LLVM vectorises a floating-point min / max reduction only with those flags, which numba's
  ``min`` / ``max`` (a compare and a select) do not carry. The value is the same as theirs
  on finite inputs that are not a +0 / -0 pair (the callers' inputs are finite).
"""

from __future__ import annotations

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

#: Whether the compiled code is cached on disk (False: compiled in every process).
CACHING = True


def jit(fn=None, **options):
    """``numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False,
    **options)``, without the cache where none can be written (module doc)."""
    global CACHING
    if fn is None:
        return lambda f: jit(f, **options)
    opts = dict(nogil=True, error_model="numpy", boundscheck=False, **options)
    try:
        return numba.njit(cache=True, **opts)(fn)
    except RuntimeError:
        CACHING = False
        return numba.njit(cache=False, **opts)(fn)


def _float_intrinsic(name: str):
    def typer(typingctx, a, b):
        if a != b or a not in (types.float32, types.float64):
            return None

        def codegen(context, builder, signature, args):
            ty = ir.FloatType() if a == types.float32 else ir.DoubleType()
            fn = builder.module.declare_intrinsic(name, [ty], ir.FunctionType(ty, [ty, ty]))
            return builder.call(fn, args, fastmath=("nnan", "nsz"))

        return a(a, b), codegen
    typer.__name__ = name.rsplit(".", 1)[1]
    return intrinsic(typer)


#: min(a, b) of two float32 or two float64 (module doc)
fmin = _float_intrinsic("llvm.minnum")
#: max(a, b) of two float32 or two float64 (module doc)
fmax = _float_intrinsic("llvm.maxnum")


__all__ = ["jit", "fmin", "fmax", "CACHING"]
