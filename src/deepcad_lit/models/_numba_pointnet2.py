"""The numba-compiled loops of PointNet++'s sampling and grouping (imported by
:func:`deepcad_lit.models.pointnet2.native_kernel` only, so that importing the models does
not import numba). Float32 and float64 inputs, each compiled on first use and cached on disk
(:mod:`deepcad_lit._numba_support`); they release the GIL, so threads run clouds in parallel.

:func:`fps`: farthest point sampling with the arithmetic of the torch loop it replaces
(:func:`deepcad_lit.models.pointnet2.farthest_point_sample`), operation for operation in the
input's dtype: ``d = (dx*dx + dy*dy) + dz*dz``, no fused multiply-add, the running minimum
``min(nearest, d)``, then the first index of the largest minimum. Each pass over the cloud
makes the distances, the minima and their largest value in one vectorised loop, then finds
the first point that holds that value (a short scan: it stops there). The same indices as
the torch loop, ties included.

:func:`first_in_ball`: the ball query's selection from the test values torch computes
(``lhs < rhs``, the matrix-product form of the squared distance): for each centre the first
``k`` points in index order that pass, the rest of the slots the first one found; -1 in the
first slot of a centre none passes (the caller fills in its nearest point). It stops at the
``k``-th point found, where ranking every point (``topk``) reads the whole row.
"""

from __future__ import annotations

import numpy as np

from deepcad_lit._numba_support import fmax, fmin, jit


@jit
def fps_cloud(x, y, z, nearest, out, start):
    """One cloud: x, y, z (N,) the coordinates; nearest (N,) scratch of their dtype; out (n,)
    int64 the sampled indices, the first ``start``."""
    n_points = x.shape[0]
    for j in range(n_points):
        nearest[j] = np.inf
    cur = start
    for i in range(out.shape[0]):
        out[i] = cur
        cx, cy, cz = x[cur], y[cur], z[cur]
        dx, dy, dz = x[0] - cx, y[0] - cy, z[0] - cz
        best = fmin(nearest[0], dx * dx + dy * dy + dz * dz)
        nearest[0] = best
        for j in range(1, n_points):
            dx = x[j] - cx
            dy = y[j] - cy
            dz = z[j] - cz
            m = fmin(nearest[j], dx * dx + dy * dy + dz * dz)
            nearest[j] = m
            best = fmax(best, m)
        for j in range(n_points):              # the first point at the largest distance
            if nearest[j] == best:
                cur = j
                break


@jit
def fps(x, y, z, out, start):
    """Clouds x, y, z (B, N) -> out (B, n) int64 (:func:`fps_cloud` each)."""
    nearest = x[0].copy()
    for b in range(x.shape[0]):
        fps_cloud(x[b], y[b], z[b], nearest, out[b], start)


@jit
def first_in_ball(lhs, rhs, out):
    """lhs (b, S, N), rhs (b, S) of one float dtype -> out (b, S, k) int64 (module doc)."""
    b, s, n = lhs.shape
    k = out.shape[2]
    for q in range(b):
        for c in range(s):
            row = lhs[q, c]
            limit = rhs[q, c]
            dest = out[q, c]
            found = 0
            for j in range(n):
                if row[j] < limit:
                    dest[found] = j
                    found += 1
                    if found == k:
                        break
            if found == 0:
                dest[0] = -1
            else:
                for f in range(found, k):
                    dest[f] = dest[0]
