"""Lines over a picture: projected segments sampled to pixels and drawn with a depth test,
and the silhouette segments of a mesh's curved surfaces."""

from __future__ import annotations

import numpy as np

from .canvas import _disc


def _segments_to_pixels(seg: np.ndarray, n: int, step: float = 0.5) -> np.ndarray:
    """Projected segments (S, 2 ends, 3) -> (P, 3) samples every ``step`` pixels along them."""
    if len(seg) == 0:
        return np.zeros((0, 3))
    length = np.linalg.norm(seg[:, 1, :2] - seg[:, 0, :2], axis=1)
    k = np.maximum(np.ceil(length / step).astype(np.int64), 1) + 1
    idx = np.repeat(np.arange(len(seg)), k)
    local = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
    t = (local / (k[idx] - 1))[:, None]
    return seg[idx, 0] * (1.0 - t) + seg[idx, 1] * t


def _draw_lines(mask: np.ndarray, samples: np.ndarray, depth_max: np.ndarray | None,
                bias: float, width: float) -> None:
    """Set ``mask`` (n, n) bool where lines through ``samples`` (P, 3: x, y, depth) pass the
    depth test ``depth <= depth_max + bias`` at their own pixel, ``width`` pixels wide."""
    n = mask.shape[0]
    if len(samples) == 0:
        return
    px = np.floor(samples[:, 0]).astype(np.int64)
    py = np.floor(samples[:, 1]).astype(np.int64)
    ok = (px >= 0) & (px < n) & (py >= 0) & (py < n)
    px, py, z = px[ok], py[ok], samples[ok, 2]
    if depth_max is not None:
        vis = z <= depth_max[py, px] + bias
        px, py = px[vis], py[vis]
    dy, dx = _disc(width / 2.0)
    yy = (py[:, None] + dy[None, :]).ravel()
    xx = (px[:, None] + dx[None, :]).ravel()
    ok = (xx >= 0) & (xx < n) & (yy >= 0) & (yy < n)
    mask[yy[ok], xx[ok]] = True


def _contour_segments(vertices: np.ndarray, vn: np.ndarray, faces: np.ndarray,
                      forward: np.ndarray) -> np.ndarray:
    """(S, 2, 3) silhouette segments of curved surfaces: the zero line of ``vn . forward``,
    with ``vn`` (V, 3) the vertex normals, interpolated linearly over each triangle. Every
    segment lies on its triangle, so it passes the depth test where it is seen."""
    if len(faces) == 0:
        return np.zeros((0, 2, 3))
    g = vn @ forward                                       # (V,) sign: facing away or not
    gf = g[faces]                                          # (F, 3)
    s = gf > 0
    cross = (s != np.roll(s, -1, axis=1))                  # edge k: corners k, k+1
    two = cross.sum(axis=1) == 2
    if not two.any():
        return np.zeros((0, 2, 3))
    tri = vertices[faces[two]]                             # (T, 3, 3)
    ga, gb = gf[two], np.roll(gf[two], -1, axis=1)
    t = np.divide(ga, ga - gb, out=np.full_like(ga, 0.5), where=(ga - gb) != 0)
    pts = tri + t[..., None] * (np.roll(tri, -1, axis=1) - tri)   # (T, 3 edges, 3)
    cr = cross[two]
    order = np.argsort(~cr, axis=1, kind="stable")[:, :2]          # the two crossing edges
    return np.take_along_axis(pts, order[..., None], axis=1)
