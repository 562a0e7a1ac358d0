"""Headless pictures of solids, meshes and point clouds, and gallery grids of them.

A small software renderer in numpy + Pillow (no display, no GPU, no OpenGL, no torch): an
orthographic camera that never moves (:data:`VIEW_FROM`, :data:`UP`), z-buffer rasterisation
of the tessellated triangles, Lambert shading with one fixed light plus ambient, one part
colour, and the solid's B-rep edges plus its silhouettes drawn as dark lines with a depth test
(hidden edges are not drawn), on white, supersampled for anti-aliasing.

Framing (:class:`Framing`): by default (``fit=True``) a picture frames the object's own
bounding box as the camera sees it, so the whole shape is drawn whatever its size and place (a
decoded model may leave the normalised cube, or be a speck in it); ``fit=False`` shows the
cube ``[-FRAME_CUBE, FRAME_CUBE]^3`` of normalised units, one fixed scale that cuts off what
leaves it. A picture's framing can be stored in its PNG (:func:`save_png`, :func:`load_png`),
so that pictures drawn apart can later be shown at one scale: :func:`at_one_scale` shrinks
the tiles of smaller shapes to the scale of the largest (a ground truth beside its
reconstruction: a size error stays visible), and a shape too small to read at that scale keeps
its own, which :func:`pair_gallery` and :func:`gallery` say in its caption.

Images are ``(H, W, 3) uint8`` RGB arrays throughout. :func:`render_job` is a
:data:`deepcad_lit.cad.workers.CloudJob`, so pictures of many models are made in the
fault-isolated workers of :mod:`deepcad_lit.cad.workers` (:func:`render_many`)::

    from deepcad_lit.cad.render import render_many, gallery, save_png
    images = render_many(["a.json", "b.step", vec])          # [(image | None, reason)]
    save_png(gallery([im if im is not None else r for im, r in images]), "gallery.png")
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .atomic import atomic_path
from .errors import CADFormatError

# --- the fixed camera, light and colours ------------------------------------------------------

# Where the camera looks from (towards the origin): front-right, above; not the exact
# isometric (1, -1, 1), whose view lines up the edges of axis-aligned boxes.
VIEW_FROM = (1.0, -1.35, 1.2)
# World up (z), drawn upwards.
UP = (0.0, 0.0, 1.0)
# Towards the light, in world coordinates: from above, a little left of the camera, so the
# three visible faces of an axis-aligned box get three clearly different shades.
LIGHT_FROM = (0.35, -0.9, 1.25)
AMBIENT = 0.45
DIFFUSE = 0.58
# The part colour (RGB 0-255) and the lines.
PART_COLOR = (150, 184, 222)
EDGE_COLOR = (30, 34, 40)
BACKGROUND = (255, 255, 255)
# fit=False frames this cube of normalised units: the DeepCAD normalisation puts every model
# in [-0.75, 0.75]^3 (its largest |bounding-box corner| is 0.75); a reconstruction that
# strays beyond is cut at the picture's border (fit=True, the default, never cuts).
FRAME_CUBE = 0.75
# Empty border around the framed region, as a fraction of the half width: the cube's
# projection (fit=False), the object's own (fit=True).
MARGIN = 0.03
FIT_MARGIN = 0.1
# At one scale (at_one_scale), a shape keeps at least this share of the width it has in its
# own picture; a smaller one is drawn at its own scale instead (and its caption says so).
ONE_SCALE_MIN_SHARE = 0.25
# The PNG text key under which save_png stores a picture's Framing.
FRAME_KEY = "deepcad_lit.framing"
# Anti-aliasing: the image is drawn this many times larger, then box-filtered down.
SUPERSAMPLE = 2
# Line width of edges in output pixels; dot radius of point clouds in output pixels.
EDGE_WIDTH = 1.3
POINT_RADIUS = 1.6
# An edge point is drawn when it is no further than the surface around it plus this many
# output pixels (in world units) - edges lie on the surface, so they must tie with it.
EDGE_DEPTH_BIAS_PX = 1.5
# B-rep edges between faces whose normals differ by less than this (degrees) are not drawn.
SMOOTH_EDGE_DEG = 12.0
# Candidate pixels per rasterisation chunk (bounds the memory: ~40 bytes each).
_CHUNK = 3_000_000
# Captions: at most this many lines under a tile, then "...".
CAPTION_LINES = 2
PLACEHOLDER_COLOR = (232, 232, 232)
TEXT_COLOR = (40, 40, 40)

Color = Union[Sequence[int], None]


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def camera_basis() -> np.ndarray:
    """(3, 3): rows ``right``, ``up``, ``forward`` (into the scene) of the fixed camera."""
    forward = -_unit(VIEW_FROM)
    right = _unit(np.cross(forward, UP))
    up = np.cross(right, forward)
    return np.stack([right, up, forward])


# --- framing -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Framing:
    """What one picture shows: the square of the camera's screen plane centred on ``center``
    (screen x, y) with half width ``half``, in world units (normalised units for DeepCAD
    models). Two pictures of equal pixel size with equal ``half`` are drawn at one scale."""

    center: tuple[float, float]
    half: float

    @classmethod
    def fit(cls, points: np.ndarray, margin: float = FIT_MARGIN) -> "Framing":
        """The framing of the bounding box of ``points`` (N, 3) as the camera sees it, with
        ``margin`` (a fraction of the half width) of empty border; the cube's framing where
        there are no finite points."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not len(pts):
            return cls.cube()
        q = pts @ camera_basis()[:2].T
        lo, hi = q.min(axis=0), q.max(axis=0)
        half = max(float((hi - lo).max()) / 2.0, 1e-9)
        c = (lo + hi) / 2.0
        return cls((float(c[0]), float(c[1])), half * (1.0 + margin))

    @classmethod
    def cube(cls) -> "Framing":
        """The fixed framing of ``fit=False``: the cube [-FRAME_CUBE, FRAME_CUBE]^3."""
        # The projection of the cube [-c, c]^3 spans c * sum|row| along each screen axis.
        half = FRAME_CUBE * float(np.abs(camera_basis()[:2]).sum(axis=1).max())
        return cls((0.0, 0.0), half * (1.0 + MARGIN))

    def to_json(self) -> str:
        return json.dumps({"center": list(self.center), "half": self.half})

    @classmethod
    def from_json(cls, text: str) -> "Framing | None":
        """The framing :meth:`to_json` wrote; None for text that is not one."""
        try:
            d = json.loads(text)
            center, half = (float(d["center"][0]), float(d["center"][1])), float(d["half"])
        except (ValueError, TypeError, KeyError, IndexError):
            return None
        ok = half > 0 and all(math.isfinite(v) for v in (*center, half))
        return cls(center, half) if ok else None


class _Frame:
    """World -> pixel mapping of one picture: ``(x_px, y_px, depth)`` at ``n`` pixels wide."""

    def __init__(self, center: np.ndarray, half: float, n: int):
        self.basis = camera_basis()
        self.center = np.asarray(center, dtype=np.float64)   # (2,) screen-plane centre
        self.half = float(half)                              # world half width shown
        self.n = int(n)
        self.px_world = 2.0 * self.half / self.n             # world size of one pixel

    def project(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3): pixel x, pixel y (down), depth (world units)."""
        q = np.asarray(p, dtype=np.float64) @ self.basis.T
        s = self.n / (2.0 * self.half)
        x = (q[..., 0] - self.center[0]) * s + self.n / 2.0
        y = self.n / 2.0 - (q[..., 1] - self.center[1]) * s
        return np.stack([x, y, q[..., 2]], axis=-1)


def _framing(points: np.ndarray, fit: bool, frame: Framing | None) -> Framing:
    """``frame`` if given, else the points' own (``fit``) or the cube's framing."""
    if frame is not None:
        return frame
    return Framing.fit(points) if fit else Framing.cube()


# --- rasterisation -------------------------------------------------------------------------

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


def _disc(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel offsets (dy, dx) of a disc of ``radius`` pixels (at least the centre)."""
    r = max(int(math.ceil(radius)), 0)
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    m = dy ** 2 + dx ** 2 <= max(radius, 0.5) ** 2
    return dy[m], dx[m]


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


def _finish(rgb: np.ndarray, size: int, ss: int) -> np.ndarray:
    """Box-filter a (size*ss, size*ss, 3) float picture down to (size, size, 3) uint8."""
    if ss > 1:
        rgb = rgb.reshape(size, ss, size, ss, 3).mean(axis=(1, 3))
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _check_size(size: int) -> int:
    size = int(size)
    if size < 8:
        raise ValueError(f"size={size}: a picture needs at least 8 pixels")
    return size


# --- the public renderers --------------------------------------------------------------------

def render_mesh(vertices: np.ndarray, faces: np.ndarray,
                edges: Sequence[np.ndarray] | None = None, size: int = 256, fit: bool = True,
                color: Color = None, supersample: int = SUPERSAMPLE,
                frame: Framing | None = None) -> np.ndarray:
    """A shaded picture of a triangle mesh: (size, size, 3) uint8 RGB on white
    (:func:`render_mesh_framed` without its framing)."""
    return render_mesh_framed(vertices, faces, edges, size, fit, color, supersample, frame)[0]


def render_mesh_framed(vertices: np.ndarray, faces: np.ndarray,
                       edges: Sequence[np.ndarray] | None = None, size: int = 256,
                       fit: bool = True, color: Color = None, supersample: int = SUPERSAMPLE,
                       frame: Framing | None = None) -> tuple[np.ndarray, Framing]:
    """A shaded picture of a triangle mesh, (size, size, 3) uint8 RGB on white, and the
    :class:`Framing` it shows.

    ``vertices`` (V, 3) float, world units (normalised units for DeepCAD models); ``faces``
    (F, 3) int indices into them (either winding: shading is two-sided). ``edges``: polylines
    (K, 3) each, in the same units (a solid's B-rep edges), drawn dark where not hidden by
    the surface; the silhouettes of curved faces (where the vertex normals, shared within
    a face, turn away from the camera; consistent winding within a face assumed) and the
    outline are drawn as well. ``fit=True`` frames the mesh's own bounding box (the whole
    mesh is drawn, with an empty border); ``fit=False`` the cube [-FRAME_CUBE, FRAME_CUBE]^3
    (one scale for every model; what leaves the cube is cut); ``frame`` a given framing.
    ``color``: RGB 0-255 (default :data:`PART_COLOR`). ``supersample``: drawn that many times
    larger, then averaged down.
    """
    size = _check_size(size)
    ss = max(int(supersample), 1)
    n = size * ss
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    polylines = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in (edges or [])]
    framing = _framing(vertices[faces.ravel()] if len(faces) else vertices, fit, frame)
    frame = _Frame(np.asarray(framing.center), framing.half, n)
    color = PART_COLOR if color is None else tuple(color)

    tri_world = vertices[faces]                                  # (F, 3, 3)
    tri = frame.project(tri_world)                               # (F, 3, 3) px, px, depth
    depth, face, weights = _rasterize(tri, n)

    # Normals: per triangle (area-weighted, as wound) and per vertex (their sums around each
    # vertex; vertices are shared within a smooth face, so curved faces shade smoothly and
    # creases stay sharp). Two-sided: a corner's normal is turned to the camera when its
    # triangle faces away. Lambert per corner, interpolated over the triangle (Gouraud).
    raw = np.cross(tri_world[:, 1] - tri_world[:, 0], tri_world[:, 2] - tri_world[:, 0])
    forward = frame.basis[2]
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], raw)
    away = raw @ forward > 0
    corner = vn[faces]                                           # (F, 3, 3)
    corner[away] *= -1.0
    corner_n = np.linalg.norm(corner, axis=2, keepdims=True)
    corner = np.divide(corner, corner_n, out=np.zeros_like(corner), where=corner_n > 0)
    light = AMBIENT + DIFFUSE * np.clip(corner @ _unit(LIGHT_FROM), 0.0, 1.0)   # (F, 3)

    fg = face >= 0
    f_fg = face[fg]
    w = weights[fg].astype(np.float64)
    k = (light[f_fg, 0] * (1.0 - w[:, 0] - w[:, 1]) + light[f_fg, 1] * w[:, 0]
         + light[f_fg, 2] * w[:, 1])
    rgb = np.empty((n * n, 3))
    rgb[:] = BACKGROUND
    rgb[fg] = np.asarray(color, dtype=np.float64)[None, :] * np.clip(k, 0.0, 1.0)[:, None]
    rgb = rgb.reshape(n, n, 3)

    # Lines: B-rep edges, silhouettes, outline; depth-tested against the surface nearby.
    line = np.zeros((n, n), dtype=bool)
    depth2 = depth.reshape(n, n)
    depth_max = _dilate_max(depth2, 1)               # background: inf, every line passes
    bias = EDGE_DEPTH_BIAS_PX * ss * frame.px_world
    width = EDGE_WIDTH * ss
    segs = [np.stack([p[:-1], p[1:]], axis=1) for p in polylines if len(p) >= 2]
    segs.append(_contour_segments(vertices, vn, faces, forward))
    seg = np.concatenate(segs) if segs else np.zeros((0, 2, 3))
    if len(seg):
        _draw_lines(line, _segments_to_pixels(frame.project(seg), n), depth_max, bias, width)
    fg2 = fg.reshape(n, n)
    outline = fg2 & ~_erode(fg2)
    line |= outline
    rgb[line] = EDGE_COLOR
    return _finish(rgb, size, ss), framing


def _erode(mask: np.ndarray) -> np.ndarray:
    """Binary erosion with the 4-neighbourhood (outside the picture counts as background)."""
    pad = np.pad(mask, 1, constant_values=False)
    return (mask & pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:])


def edge_polylines(solid, tolerance: float, smooth_angle: float = SMOOTH_EDGE_DEG
                   ) -> list[np.ndarray]:
    """The B-rep edges of a build123d shape as (K, 3) float64 polylines, curves discretised to
    chordal ``tolerance`` (in the solid's units).

    Left out: edges between two faces that meet smoothly (normals within ``smooth_angle``
    degrees at the edge's middle, e.g. the seams of a cylinder or the facets of a polygon
    with hundreds of sides), which a drawing does not show; edges with no two faces (a shell's
    border) are kept.
    """
    from build123d import GeomType

    faces_of: dict = {}
    for face in solid.faces():
        for edge in face.edges():
            faces_of.setdefault(edge, []).append(face)
    cos_smooth = math.cos(math.radians(smooth_angle))
    plane_normals: dict = {}
    out = []
    for edge in solid.edges():
        try:
            if _is_smooth(edge, faces_of.get(edge, []), cos_smooth, plane_normals):
                continue
            if edge.geom_type == GeomType.LINE:
                pts = [edge.position_at(0.0), edge.position_at(1.0)]
            else:
                pts = edge.positions(deflection=tolerance)
        except Exception:                      # a degenerate edge: nothing to draw
            continue
        arr = np.array([(p.X, p.Y, p.Z) for p in pts], dtype=np.float64).reshape(-1, 3)
        if len(arr) >= 2:
            out.append(arr)
    return out


def _is_smooth(edge, faces: list, cos_smooth: float, plane_normals: dict) -> bool:
    """Whether ``edge`` joins its faces smoothly: a seam (one face on both sides), or two
    faces whose normals at the edge's middle are within the angle (either orientation).
    ``plane_normals``: a cache of the normals of planar faces, filled as it goes."""
    from build123d import GeomType

    unique = []
    for f in faces:
        if not any(f.is_same(g) for g in unique):
            unique.append(f)
    if len(unique) == 1 and _occ_is_seam(edge, unique[0]):
        return True                                # a seam: the face meets itself
    if len(unique) != 2:
        return False
    mid = None
    normals = []
    for f in unique:
        n = plane_normals.get(f)
        if n is None:
            if f.geom_type == GeomType.PLANE:        # one normal for all its edges
                n = plane_normals[f] = np.array(tuple(f.normal_at()))
            else:
                mid = edge.position_at(0.5) if mid is None else mid
                n = np.array(tuple(f.normal_at(mid)))
        normals.append(n)
    n0, n1 = normals
    return abs(float(n0 @ n1)) >= cos_smooth * float(np.linalg.norm(n0) * np.linalg.norm(n1))


def _occ_is_seam(edge, face) -> bool:
    """Whether ``edge`` is a seam of ``face`` (build123d lists a seam once, like any edge)."""
    from OCP.BRep import BRep_Tool
    return bool(BRep_Tool.IsClosed_s(edge.wrapped, face.wrapped))


def render_solid(solid, size: int = 256, fit: bool = True, color: Color = None,
                 supersample: int = SUPERSAMPLE, frame: Framing | None = None) -> np.ndarray:
    """A shaded picture of a build123d Part / Solid / Compound with its B-rep edges:
    (size, size, 3) uint8 (:func:`render_solid_framed` without its framing)."""
    return render_solid_framed(solid, size, fit, color, supersample, frame)[0]


def render_solid_framed(solid, size: int = 256, fit: bool = True, color: Color = None,
                        supersample: int = SUPERSAMPLE, frame: Framing | None = None
                        ) -> tuple[np.ndarray, Framing]:
    """A shaded picture of a build123d Part / Solid / Compound with its B-rep edges,
    (size, size, 3) uint8, and the :class:`Framing` it shows. Units are the solid's
    (``fit=False`` assumes normalised units; framing as :func:`render_mesh_framed`). Raises
    InvalidSolidError if it has no surface to draw."""
    from .points import mesh_tolerance, tessellate

    tol = mesh_tolerance(solid)
    vertices, faces = tessellate(solid, tol)
    return render_mesh_framed(vertices, faces, edge_polylines(solid, tol), size=size, fit=fit,
                              color=color, supersample=supersample, frame=frame)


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


# --- text, tiles and grids -------------------------------------------------------------------

def _font(px: int):
    try:
        return ImageFont.load_default(size=px)
    except TypeError:                       # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def _font_px(width: int) -> int:
    return int(min(max(round(width / 19), 10), 18))


def _text_width(font, text: str) -> float:
    return float(font.getlength(text))


def _wrap(text: str, font, width: float, max_lines: int | None) -> list[str]:
    """``text`` broken into lines no wider than ``width`` pixels (words first, then within
    long words such as paths); past ``max_lines`` the last line ends in an ellipsis."""
    lines: list[str] = []
    for para in str(text).splitlines() or [""]:
        cur = ""
        for word in para.split(" "):
            cand = word if not cur else cur + " " + word
            if _text_width(font, cand) <= width:
                cur = cand
                continue
            if cur:
                lines.append(cur)
            cur = ""
            while _text_width(font, word) > width and len(word) > 1:
                k = len(word)
                while k > 1 and _text_width(font, word[:k]) > width:
                    k -= 1
                lines.append(word[:k])
                word = word[k:]
            cur = word
        lines.append(cur)
    if max_lines is not None and len(lines) > max_lines:
        last = lines[max_lines - 1]
        while last and _text_width(font, last + "\u2026") > width:
            last = last[:-1]
        lines = lines[:max_lines - 1] + [last + "\u2026"]
    return lines


def _line_height(font) -> int:
    box = font.getbbox("Ag")
    return int(box[3] - box[1]) + 4


def _as_rgb(image: Any, size: int) -> np.ndarray:
    """An (H, W, 3) uint8 picture from an image array ((H, W), (H, W, 3|4)), or a placeholder
    for a string (a failure reason) or None."""
    if image is None:
        return placeholder("no picture", size)
    if isinstance(image, str):
        return placeholder(image, size)
    a = np.asarray(image)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"an image of shape {a.shape}: expected (H, W) or (H, W, 3|4)")
    return np.ascontiguousarray(a[..., :3])


def placeholder(text: str, size: int = 256) -> np.ndarray:
    """A light-grey (size, size, 3) uint8 tile with ``text`` wrapped in it (the tile of a model
    that has no picture: its failure reason)."""
    size = _check_size(size)
    img = Image.new("RGB", (size, size), PLACEHOLDER_COLOR)
    draw = ImageDraw.Draw(img)
    font = _font(_font_px(size))
    pad = max(size // 16, 4)
    lh = _line_height(font)
    lines = _wrap(text, font, size - 2 * pad, max(1, (size - 2 * pad) // lh))
    y = (size - lh * len(lines)) // 2
    for line in lines:
        x = (size - _text_width(font, line)) / 2
        draw.text((x, y), line, fill=TEXT_COLOR, font=font)
        y += lh
    draw.rectangle([0, 0, size - 1, size - 1], outline=(200, 200, 200))
    return np.asarray(img)


def _text_strip(text: str, width: int, font_px: int | None = None,
                max_lines: int | None = CAPTION_LINES, bold: bool = False) -> np.ndarray:
    font = _font(font_px or _font_px(width))
    lh = _line_height(font)
    lines = _wrap(text, font, width - 4, max_lines)
    img = Image.new("RGB", (width, lh * len(lines) + 4), BACKGROUND)
    draw = ImageDraw.Draw(img)
    for i, line in enumerate(lines):
        x = max((width - _text_width(font, line)) / 2, 2)
        draw.text((x, 2 + i * lh), line, fill=TEXT_COLOR, font=font,
                  stroke_width=1 if bold else 0, stroke_fill=TEXT_COLOR)
    return np.asarray(img)


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (H, W, 3) with ``text`` under it, centred, wrapped to its width and cut to
    :data:`CAPTION_LINES` lines: (H + strip, W, 3) uint8."""
    img = _as_rgb(image, 256)
    font_px = _font_px(min(img.shape[0], img.shape[1]))      # a pair's caption: a tile's font
    return np.concatenate([img, _text_strip(text, img.shape[1], font_px)], axis=0)


def _pad_to(img: np.ndarray, h: int, w: int) -> np.ndarray:
    out = np.empty((h, w, 3), dtype=np.uint8)
    out[:] = BACKGROUND
    out[: img.shape[0], : img.shape[1]] = img
    return out


def _shrink(image: np.ndarray, share: float) -> np.ndarray:
    """``image`` (H, W, 3) uint8 drawn ``share`` (0 < share <= 1) times as large, centred on
    white in a picture of its own size."""
    if share >= 0.999:
        return image
    h, w = image.shape[:2]
    nh, nw = max(int(round(h * share)), 1), max(int(round(w * share)), 1)
    small = np.asarray(Image.fromarray(image, "RGB").resize((nw, nh), Image.LANCZOS))
    out = np.empty_like(image)
    out[:] = BACKGROUND
    y, x = (h - nh) // 2, (w - nw) // 2
    out[y:y + nh, x:x + nw] = small
    return out


def at_one_scale(images: Sequence[Any], frames: Sequence[Framing | None],
                 min_share: float = ONE_SCALE_MIN_SHARE) -> tuple[list[Any], list[float | None]]:
    """Pictures drawn each on its own framing (:func:`render_solid_framed`), shown at one
    scale: that of the largest framing, so every shape still fits its tile.

    ``images``: (S, S, 3) uint8 pictures of one size, or placeholders (a str, None), each
    with its ``frames`` item (None: unknown, left as it is). A picture whose shape would keep
    less than ``min_share`` of its width at that scale is left at its own scale.

    Returns (the pictures, ``zoom``): ``zoom[i]`` is 1.0 for a picture at the one scale, the
    factor by which picture i is drawn larger than that scale where it keeps its own (> 1),
    None where it has no framing.
    """
    items, frames = list(images), list(frames)
    if len(items) != len(frames):
        raise ValueError(f"{len(frames)} framings for {len(items)} images")
    halves = [f.half if f is not None and isinstance(im, np.ndarray) else None
              for im, f in zip(items, frames)]
    known = [h for h in halves if h is not None]
    if not known:
        return items, [None] * len(items)
    ref = max(known)
    out: list[Any] = []
    zoom: list[float | None] = []
    for im, h in zip(items, halves):
        if h is None:
            out.append(im)
            zoom.append(None)
        elif h / ref >= min_share:
            out.append(_shrink(np.asarray(im, dtype=np.uint8), h / ref))
            zoom.append(1.0)
        else:
            out.append(im)
            zoom.append(ref / h)
    return out, zoom


def _times(x: float) -> str:
    return f"{x:.1f}x" if x < 100 else f"{x:.0f}x"


def scale_note(left: Framing | None, right: Framing | None, zoom: Sequence[float | None],
               right_label: str = "reconstruction") -> str | None:
    """The caption line of a pair that :func:`at_one_scale` could not show at one scale
    (``zoom`` of the two), e.g. ``"different scales: reconstruction 8.2x larger"``; None where
    both are at one scale (or either has no picture)."""
    if left is None or right is None or all(z in (None, 1.0) for z in zoom):
        return None
    ratio = right.half / left.half
    word = "larger" if ratio > 1 else "smaller"
    return f"different scales: {right_label} {_times(max(ratio, 1 / ratio))} {word}"


def gallery(images: Sequence[Any], captions: Sequence[str] | None = None,
            cols: int | None = None, title: str | None = None, gap: int = 6,
            frames: Sequence[Framing | None] | None = None) -> np.ndarray:
    """A grid of pictures, row by row: (H, W, 3) uint8 on white.

    ``images``: (H, W, 3) arrays (tiles of different sizes are padded to the largest); a str
    item becomes a :func:`placeholder` with that text (a failure reason), None a blank one.
    ``captions``: one text per image, under it (wrapped, cut to two lines). ``cols``: tiles
    per row (default: about square). ``title``: a line over the grid. ``frames``: each
    picture's :class:`Framing` (or None): the pictures are then shown at one scale
    (:func:`at_one_scale`), and the caption of one too small for it starts with the line
    ``"drawn Nx larger"``; without ``frames`` each tile keeps the scale it was drawn at.
    """
    items = list(images)
    if captions is not None and len(captions) != len(items):
        raise ValueError(f"{len(captions)} captions for {len(items)} images")
    if frames is not None:
        items, zoom = at_one_scale(items, frames)
        notes = [f"drawn {_times(z)} larger" if z not in (None, 1.0) else None for z in zoom]
        if any(notes):
            base = list(captions) if captions is not None else [""] * len(items)
            captions = [f"{n}\n{c}" if n else c for n, c in zip(notes, base)]
    ref = next((np.asarray(i).shape[0] for i in items if i is not None and
                not isinstance(i, str)), 256)
    tiles = [_as_rgb(i, ref) for i in items]
    if captions is not None:
        tiles = [caption(t, c) for t, c in zip(tiles, captions)]
    if not tiles:
        tiles = [placeholder("no pictures", ref)]
    cols = int(cols) if cols else max(1, math.ceil(math.sqrt(len(tiles))))
    cols = min(cols, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    th = max(t.shape[0] for t in tiles)
    tw = max(t.shape[1] for t in tiles)
    H = rows * th + (rows + 1) * gap
    W = cols * tw + (cols + 1) * gap
    out = np.empty((H, W, 3), dtype=np.uint8)
    out[:] = BACKGROUND
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        out[y:y + th, x:x + tw] = _pad_to(t, th, tw)
    if title:
        strip = _text_strip(title, W, font_px=_font_px(min(th, tw)) + 4, max_lines=None,
                            bold=True)
        out = np.concatenate([strip, out], axis=0)
    return out


def pair_gallery(left: Sequence[Any], right: Sequence[Any], captions: Sequence[str] | None = None,
                 left_label: str = "ground truth", right_label: str = "reconstruction",
                 cols: int | None = None, title: str | None = None,
                 left_frames: Sequence[Framing | None] | None = None,
                 right_frames: Sequence[Framing | None] | None = None) -> np.ndarray:
    """A grid of pairs, each ``left[i]`` beside ``right[i]`` (e.g. ground truth beside its
    reconstruction) under their two labels, with ``captions[i]`` under the pair: (H, W, 3)
    uint8. Items as in :func:`gallery` (a str: a placeholder with the failure reason).
    ``cols``: pairs per row (default: about square).

    ``left_frames`` / ``right_frames``: each picture's :class:`Framing` (or None). Each pair
    is then shown at one scale (:func:`at_one_scale`: the smaller shape shrunk to the larger
    one's scale, so a size error shows); a pair that cannot be (one shape under
    :data:`ONE_SCALE_MIN_SHARE` of the other's width) keeps each picture's own scale, and its
    caption starts with :func:`scale_note`'s line (``"different scales: ..."``).
    """
    left, right = list(left), list(right)
    if len(left) != len(right):
        raise ValueError(f"{len(left)} left pictures for {len(right)} right ones")
    if left_frames is not None or right_frames is not None:
        lf = list(left_frames) if left_frames is not None else [None] * len(left)
        rf = list(right_frames) if right_frames is not None else [None] * len(right)
        if len(lf) != len(left) or len(rf) != len(right):
            raise ValueError(f"{len(lf)} + {len(rf)} framings for {len(left)} pairs")
        base = list(captions) if captions is not None else [""] * len(left)
        notes = []
        for i in range(len(left)):
            (left[i], right[i]), zoom = at_one_scale([left[i], right[i]], [lf[i], rf[i]])
            notes.append(scale_note(lf[i], rf[i], zoom, right_label))
        if any(notes):
            captions = [f"{n}\n{c}" if n else c for n, c in zip(notes, base)]
    ref = next((np.asarray(i).shape[0] for i in left + right if i is not None and
                not isinstance(i, str)), 256)
    pairs = []
    for a, b in zip(left, right):
        a, b = _as_rgb(a, ref), _as_rgb(b, ref)
        h, w = max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1])
        la, lb = _text_strip(left_label, w, max_lines=1), _text_strip(right_label, w, max_lines=1)
        hh = max(la.shape[0], lb.shape[0])
        head = np.concatenate([_pad_to(la, hh, w), _pad_to(lb, hh, w)], axis=1)
        body = np.concatenate([_pad_to(a, h, w), _pad_to(b, h, w)], axis=1)
        pairs.append(np.concatenate([head, body], axis=0))
    if cols is None and pairs:
        cols = max(1, math.ceil(math.sqrt(len(pairs) / 2)))
    return gallery(pairs, captions, cols=cols, title=title, gap=10)


def save_png(image: np.ndarray, path: str | os.PathLike, frame: Framing | None = None) -> Path:
    """Write an (H, W, 3) uint8 picture as a PNG at ``path``, atomically; returns the path.
    ``frame``: the picture's :class:`Framing`, stored in the PNG (:func:`load_png`)."""
    from PIL.PngImagePlugin import PngInfo

    path = Path(path)
    img = Image.fromarray(_as_rgb(image, 256), "RGB")
    info = None
    if frame is not None:
        info = PngInfo()
        info.add_text(FRAME_KEY, frame.to_json())
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG", pnginfo=info)
    return path


def load_png(path: str | os.PathLike) -> tuple[np.ndarray, Framing | None]:
    """(the (H, W, 3) uint8 picture of a PNG file, the :class:`Framing` :func:`save_png`
    stored in it or None)."""
    with Image.open(path) as im:
        text = getattr(im, "text", {}) or {}
        frame = Framing.from_json(text[FRAME_KEY]) if FRAME_KEY in text else None
        return np.asarray(im.convert("RGB")), frame


# --- models from files, in workers ---------------------------------------------------------

RENDER_SUFFIXES = (".step", ".stp", ".h5", ".json")


def _vector_from_h5(path: str) -> np.ndarray:
    from .h5io import read_vector_file
    return read_vector_file(path, ("vec", "out_vec"))


def _import_step(path: str):
    from build123d import import_step

    if not os.path.isfile(path):
        raise CADFormatError("no such file", path)
    try:
        shape = import_step(path)
    except Exception as e:
        raise CADFormatError(f"cannot read STEP ({type(e).__name__}: {e})", path) from e
    if shape is None or shape.is_null or not shape.faces():
        raise CADFormatError("not a STEP file with a shape in it", path)
    return shape


def render_item(item: Any, size: int = 256, fit: bool = True,
                color: Color = None) -> np.ndarray:
    """The (size, size, 3) uint8 picture of one model: an (N, 17) int vector (normalised
    units), or the path of a DeepCAD ``.json`` (normalised as
    :func:`deepcad_lit.cad.workers.build_and_sample` does: scaled by its normalisation
    factor, no centring), a ``.h5`` vector file (dataset ``vec``, or ``out_vec`` of a result
    file) or a ``.step``/``.stp`` file (arbitrary units). ``fit=True`` frames each model on
    its own bounding box (the whole shape, whatever its size and place); ``fit=False`` the
    normalised cube. Raises CADFormatError / InvalidSolidError naming the item."""
    from .solid import build_solid

    if isinstance(item, (str, os.PathLike)):
        path = os.fspath(item)
        suffix = os.path.splitext(path)[1].lower()
        if suffix in (".step", ".stp"):
            solid = _import_step(path)
            return render_solid(solid, size, fit=fit, color=color)
        if suffix == ".json":
            from .json_io import load_json
            model: Any = load_json(path).normalize()
        elif suffix == ".h5":
            model = _vector_from_h5(path)
        else:
            raise CADFormatError(f"cannot render a {suffix or 'suffix-less'} file "
                                 f"(expected one of {', '.join(RENDER_SUFFIXES)})", path)
        solid = build_solid(model, path)
    else:
        solid = build_solid(np.asarray(item), None)
    return render_solid(solid, size, fit=fit, color=color)


def render_job(payload: Any, size: int, seed: int) -> np.ndarray:
    """:data:`deepcad_lit.cad.workers.CloudJob` that renders: ``(size * size, 3)`` uint8 pixel
    rows of :func:`render_item`'s picture (the pool passes ``n_points`` as ``size``; ``seed``
    is unused: pictures are deterministic). The pool wants (n, 3) arrays, hence the rows;
    :func:`image_from_rows` turns a result back into an image::

        results = sample_clouds(items, n_points=256, job=render_job, cache_dir=None)
        images = [image_from_rows(r.points) if r.valid else r.reason for r in results]

    (Pictures are not cached: :class:`~deepcad_lit.cad.workers.CloudCache` checks for
    ``n_points`` rows, so pass ``cache_dir=None``.)
    """
    del seed
    return render_item(payload, int(size)).reshape(-1, 3)


def image_from_rows(rows: np.ndarray) -> np.ndarray:
    """(S*S, 3) pixel rows (what :func:`render_job` returns, as float32 from the pool) ->
    (S, S, 3) uint8 image."""
    rows = np.asarray(rows)
    s = int(round(math.sqrt(rows.shape[0])))
    if rows.ndim != 2 or rows.shape[1] != 3 or s * s != rows.shape[0]:
        raise ValueError(f"pixel rows of shape {rows.shape}: expected (S*S, 3)")
    return np.clip(np.rint(rows), 0, 255).astype(np.uint8).reshape(s, s, 3)


def render_many(items: Sequence[Any], size: int = 256, workers: int | None = None,
                timeout: float | None = 30.0, progress: bool = False,
                context: str = "forkserver", description: str = "rendering"
                ) -> list[tuple[np.ndarray | None, str | None]]:
    """Pictures of many models (items as :func:`render_item` takes them), each made in a
    fault-isolated worker of :mod:`deepcad_lit.cad.workers` (a model that hangs or crashes
    the kernel fails alone). Returns ``[(image (size, size, 3) uint8, None) or (None,
    reason)]`` in input order; never raises for one bad model. ``workers=0``: inline."""
    from .workers import sample_clouds

    results = sample_clouds(list(items), n_points=int(size), seed=0, workers=workers,
                            timeout=timeout, cache_dir=None, progress=progress, job=render_job,
                            context=context, description=description)
    return [(image_from_rows(r.points), None) if r.valid else (None, r.reason or "failed")
            for r in results]


__all__ = [
    "VIEW_FROM", "UP", "LIGHT_FROM", "PART_COLOR", "EDGE_COLOR", "FRAME_CUBE", "camera_basis",
    "Framing", "ONE_SCALE_MIN_SHARE", "render_mesh", "render_mesh_framed", "render_solid",
    "render_solid_framed", "render_points", "render_points_framed", "edge_polylines",
    "placeholder", "caption", "gallery", "pair_gallery", "at_one_scale", "scale_note",
    "save_png", "load_png", "render_item", "render_job", "image_from_rows", "render_many",
    "RENDER_SUFFIXES",
]
