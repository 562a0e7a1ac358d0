"""Pictures of point clouds: one dot per point, nearer dots over farther ones, shaded by
depth, framed as meshes are (a cloud and its solid drawn with one framing line up)."""

from __future__ import annotations

import numpy as np

from .camera import Framing, _Frame, _framing
from .canvas import BACKGROUND, PART_COLOR, SUPERSAMPLE, Color, _check_size, _disc, _finish

# Dot radius of point clouds in output pixels.
POINT_RADIUS = 1.6


def render_points(points: np.ndarray, size: int = 256, fit: bool = True, color: Color = None,
                  supersample: int = SUPERSAMPLE, radius: float = POINT_RADIUS,
                  frame: Framing | None = None) -> np.ndarray:
    """A picture of a point cloud: (size, size, 3) uint8 (:func:`render_points_framed`
    without its framing)."""
    return render_points_framed(points, size, fit, color, supersample, radius, frame)[0]


def render_points_framed(points: np.ndarray, size: int = 256, fit: bool = True,
                         color: Color = None, supersample: int = SUPERSAMPLE,
                         radius: float = POINT_RADIUS, frame: Framing | None = None
                         ) -> tuple[np.ndarray, Framing]:
    """A picture of a point cloud, (size, size, 3) uint8, and the :class:`Framing` it shows:
    one dot of ``radius`` output pixels per point, nearer dots over farther ones, darker when
    nearer (shaded by depth).

    ``points`` (N, 3) in world units (non-finite ones left out), framed as
    :func:`render_mesh_framed` frames a mesh (``fit``, ``frame``): a cloud and its solid drawn
    with one ``frame`` line up."""
    size = _check_size(size)
    ss = max(int(supersample), 1)
    n = size * ss
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    framing = _framing(pts, fit, frame)
    frame = _Frame(np.asarray(framing.center), framing.half, n)
    color = np.asarray(PART_COLOR if color is None else color, dtype=np.float64)
    rgb = np.empty((n * n, 3))
    rgb[:] = BACKGROUND
    if len(pts):
        q = frame.project(pts)
        dmin, dmax = float(q[:, 2].min()), float(q[:, 2].max())
        t = (q[:, 2] - dmin) / max(dmax - dmin, 1e-12)           # 0 near .. 1 far
        dy, dx = _disc(radius * ss)
        px = np.floor(q[:, 0]).astype(np.int64)
        py = np.floor(q[:, 1]).astype(np.int64)
        xx = (px[:, None] + dx[None, :]).ravel()
        yy = (py[:, None] + dy[None, :]).ravel()
        owner = np.repeat(np.arange(len(pts)), len(dx))
        ok = (xx >= 0) & (xx < n) & (yy >= 0) & (yy < n)
        pix, owner = yy[ok] * n + xx[ok], owner[ok]
        z = q[owner, 2]
        depth = np.full(n * n, np.inf)
        np.minimum.at(depth, pix, z)
        win = z <= depth[pix]
        who = np.full(n * n, -1, dtype=np.int64)
        who[pix[win]] = owner[win]
        hit = who >= 0
        # Near: 0.55 x the colour; far: halfway to white.
        k = t[who[hit]][:, None]
        near, far = color * 0.55, color * 0.5 + 127.5
        rgb[hit] = near * (1.0 - k) + far * k
    return _finish(rgb.reshape(n, n, 3), size, ss), framing
