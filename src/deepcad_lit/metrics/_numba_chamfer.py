"""The numba-compiled Chamfer loops (imported by :func:`._kernel.load` only, so that
importing the metrics does not import numba).

Inputs are packed by :mod:`._kernel`: a left cloud is 4 contiguous rows of its N points
(x, y, z, |p|^2), a right cloud 4 rows of its M points (-2x, -2y, -2z, |q|^2). Each squared
distance is the expansion ``|p|^2 + |q|^2 - 2 p.q`` in float32, evaluated in the written
order as three fused multiply-adds, ``-2qx*px + (-2qy*py + (-2qz*pz + (|q|^2 + |p|^2)))``,
clamped at 0 after the minima, and the per-point minima are averaged in float64.

Loop structure (what lets LLVM vectorise it): two points of the left cloud at a time, the
inner loop over the contiguous lanes of the right cloud -- it updates the running column
minima (an array) and carries the two row minima as min-reductions. LLVM vectorises an FP
min-reduction only when the min carries no-NaN and no-signed-zero flags, which numba's
``min`` (a compare and a select) does not; :func:`_fmin` emits ``llvm.minnum`` with those
flags. The inputs are finite (the callers check), so they hold. The arithmetic itself gets
only ``contract`` (fused multiply-adds): no reassociation, so the result does not depend on
how the compiler schedules the loop, and infinities stay legal.

Compiled on first use (about a second or two) and cached by numba next to this file, or in
numba's user cache where the install is read-only; where neither can be written it is
compiled in each process (:data:`CACHING` is False). The functions release the GIL
(``nogil``), so threads run tiles in parallel.
"""

from __future__ import annotations

import numpy as np

from deepcad_lit import _numba_support
from deepcad_lit._numba_support import fmin as _fmin


def _jit(fn):
    """:func:`deepcad_lit._numba_support.jit` with fused multiply-adds allowed."""
    return _numba_support.jit(fn, fastmath={"contract"})


@_jit
def pair_cd(x, y, colmin):
    """CD of one packed pair: x (4, N), y (4, M) float32; colmin: (>= M,) float32 scratch."""
    n, m = x.shape[1], y.shape[1]
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    y0, y1, y2, y3 = y[0], y[1], y[2], y[3]
    inf = np.float32(np.inf)
    zero = np.float32(0.0)
    for j in range(m):
        colmin[j] = inf
    s_row = 0.0
    n2 = n - n % 2
    for i in range(0, n2, 2):
        ax, ay, az, an = x0[i], x1[i], x2[i], x3[i]
        bx, by, bz, bn = x0[i + 1], x1[i + 1], x2[i + 1], x3[i + 1]
        ra = inf
        rb = inf
        for j in range(m):
            qx, qy, qz, qn = y0[j], y1[j], y2[j], y3[j]
            da = qx * ax + (qy * ay + (qz * az + (qn + an)))
            db = qx * bx + (qy * by + (qz * bz + (qn + bn)))
            colmin[j] = _fmin(colmin[j], _fmin(da, db))
            ra = _fmin(ra, da)
            rb = _fmin(rb, db)
        s_row += max(ra, zero)          # float64 sums, one minimum at a time
        s_row += max(rb, zero)
    for i in range(n2, n):
        ax, ay, az, an = x0[i], x1[i], x2[i], x3[i]
        ra = inf
        for j in range(m):
            da = y0[j] * ax + (y1[j] * ay + (y2[j] * az + (y3[j] + an)))
            colmin[j] = _fmin(colmin[j], da)
            ra = _fmin(ra, da)
        s_row += max(ra, zero)
    s_col = 0.0
    for j in range(m):
        s_col += max(colmin[j], zero)
    return s_row / n + s_col / m


@_jit
def cd_tile(X, Y, out):
    """Every pair of a tile: X (ca, 4, N), Y (cb, 4, M) float32 -> out (ca, cb) float64."""
    colmin = np.empty(Y.shape[2], dtype=np.float32)
    for i in range(X.shape[0]):
        for j in range(Y.shape[0]):
            out[i, j] = pair_cd(X[i], Y[j], colmin)


@_jit
def cd_pairs(X, Y, out):
    """Paired clouds: X (P, 4, N), Y (P, 4, M) float32 -> out (P,) float64."""
    colmin = np.empty(Y.shape[2], dtype=np.float32)
    for p in range(X.shape[0]):
        out[p] = pair_cd(X[p], Y[p], colmin)


#: Whether the compiled code is cached on disk (False: compiled in every process).
CACHING = _numba_support.CACHING
