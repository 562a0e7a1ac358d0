"""Z-buffer rasterisation of projected triangles, and the 2-D filters over its result (the
depth's neighbourhood maximum, the coverage's erosion)."""

from __future__ import annotations

import numpy as np

# Candidate pixels per rasterisation chunk (bounds the memory: ~40 bytes each).
_CHUNK = 3_000_000


def _rasterize(tri: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer of projected triangles ``tri`` (F, 3 corners, 3: x_px, y_px, depth).

    Returns ``depth`` (n*n,) float64 (inf: background), ``face`` (n*n,) int64 (-1:
    background): the nearest triangle at each pixel centre, and ``weights`` (n*n, 2)
    float32: the barycentric weights of its corners 1 and 2 there (corner 0 gets the rest).
    Each triangle's bounding box of pixels is tested at once (barycentric coordinates and
    depth are affine in the pixel position under an orthographic camera), in chunks of
    :data:`_CHUNK` candidates.
    """
    depth = np.full(n * n, np.inf)
    face = np.full(n * n, -1, dtype=np.int64)
    weights = np.zeros((n * n, 2), dtype=np.float32)
    if len(tri) == 0:
        return depth, face, weights
    x, y, z = tri[..., 0], tri[..., 1], tri[..., 2]
    # Signed double area; degenerate (edge-on) triangles cover no pixel centre.
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    x0 = np.clip(np.ceil(x.min(axis=1) - 0.5), 0, n).astype(np.int64)
    x1 = np.clip(np.floor(x.max(axis=1) - 0.5), -1, n - 1).astype(np.int64)
    y0 = np.clip(np.ceil(y.min(axis=1) - 0.5), 0, n).astype(np.int64)
    y1 = np.clip(np.floor(y.max(axis=1) - 0.5), -1, n - 1).astype(np.int64)
    w, h = x1 - x0 + 1, y1 - y0 + 1
    keep = np.flatnonzero((np.abs(area) > 1e-12) & (w > 0) & (h > 0))
    if keep.size == 0:
        return depth, face, weights
    # Barycentric weights l1, l2 (of corners 1, 2) and the depth are affine in the pixel
    # position; written relative to corner 0 (u = px - x0, v = py - y0) they are
    # l1 = a1 u + b1 v, l2 = a2 u + b2 v, depth = z0 + az u + bz v, whose terms stay of the
    # triangle's own size, so float32 suffices for the weights even far from the origin.
    xk, yk, zk = x[keep], y[keep], z[keep]
    inv = 1.0 / area[keep]
    a1, b1 = (yk[:, 2] - yk[:, 0]) * inv, -(xk[:, 2] - xk[:, 0]) * inv
    a2, b2 = -(yk[:, 1] - yk[:, 0]) * inv, (xk[:, 1] - xk[:, 0]) * inv
    dz1, dz2 = zk[:, 1] - zk[:, 0], zk[:, 2] - zk[:, 0]
    az, bz = a1 * dz1 + a2 * dz2, b1 * dz1 + b2 * dz2
    bary = np.stack([a1, b1, a2, b2], axis=1).astype(np.float32)
    plane = np.stack([az, bz, zk[:, 0]], axis=1)
    x0k, y0k, wk = x0[keep], y0[keep], w[keep].astype(np.int32)
    # Pixel centre of each box's first pixel, relative to the triangle's corner 0.
    origin = np.stack([x0k + 0.5 - xk[:, 0], y0k + 0.5 - yk[:, 0]], axis=1).astype(np.float32)
    counts = (w[keep] * h[keep]).astype(np.int64)
    eps = np.float32(-1e-4)          # a shared edge's pixel centre belongs to both sides
    csum = np.cumsum(counts)
    start = 0
    while start < keep.size:
        base = csum[start - 1] if start else 0
        stop = max(int(np.searchsorted(csum, base + _CHUNK, side="right")), start + 1)
        cnt = counts[start:stop]
        total = int(cnt.sum())
        idx = np.repeat(np.arange(start, stop, dtype=np.int32), cnt)
        local = (np.arange(total, dtype=np.int32)
                 - np.repeat((np.cumsum(cnt) - cnt).astype(np.int32), cnt))
        dy, dx = np.divmod(local, wk[idx])
        o = origin[idx]
        u = dx.astype(np.float32) + o[:, 0]
        v = dy.astype(np.float32) + o[:, 1]
        c = bary[idx]
        l1 = c[:, 0] * u + c[:, 1] * v
        l2 = c[:, 2] * u + c[:, 3] * v
        inside = np.flatnonzero((l1 >= eps) & (l2 >= eps) & (l1 + l2 <= 1 - eps))
        ii = idx[inside]
        pz = plane[ii]
        zz = pz[:, 2] + pz[:, 0] * u[inside] + pz[:, 1] * v[inside]
        pix = (y0k[ii] + dy[inside]) * n + x0k[ii] + dx[inside]
        np.minimum.at(depth, pix, zz)
        win = zz <= depth[pix]
        face[pix[win]] = keep[ii[win]]
        weights[pix[win], 0] = l1[inside[win]]
        weights[pix[win], 1] = l2[inside[win]]
        start = stop
    return depth, face, weights


def _dilate_max(img: np.ndarray, r: int = 1) -> np.ndarray:
    """Max over the (2r+1)^2 neighbourhood of a 2-D array (edges padded with -inf)."""
    out = img.copy()
    pad = np.pad(img, r, constant_values=-np.inf)
    h, w = img.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dx or dy:
                np.maximum(out, pad[r + dy:r + dy + h, r + dx:r + dx + w], out=out)
    return out


def _erode(mask: np.ndarray) -> np.ndarray:
    """Binary erosion with the 4-neighbourhood (outside the picture counts as background)."""
    pad = np.pad(mask, 1, constant_values=False)
    return (mask & pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:])
