"""Shaded pictures of triangle meshes: rasterised, Lambert-shaded with one fixed light, with
their edges, silhouettes and outline drawn as dark lines where not hidden."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .camera import Framing, _Frame, _framing, _unit
from .canvas import BACKGROUND, PART_COLOR, SUPERSAMPLE, Color, _check_size, _finish
from .lines import _contour_segments, _draw_lines, _segments_to_pixels
from .raster import _dilate_max, _erode, _rasterize

# Towards the light, in world coordinates: from above, a little left of the camera, so the
# three visible faces of an axis-aligned box get three clearly different shades.
LIGHT_FROM = (0.35, -0.9, 1.25)
AMBIENT = 0.45
DIFFUSE = 0.58
# The colour of the lines.
EDGE_COLOR = (30, 34, 40)
# Line width of edges in output pixels.
EDGE_WIDTH = 1.3
# An edge point is drawn when it is no further than the surface around it plus this many
# output pixels (in world units) - edges lie on the surface, so they must tie with it.
EDGE_DEPTH_BIAS_PX = 1.5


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
