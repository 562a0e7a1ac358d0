"""Pictures of build123d solids: the tessellation drawn as a mesh with the B-rep edges a
drawing shows (edges where faces meet smoothly, and seams, left out)."""

from __future__ import annotations

import math

import numpy as np

from .camera import Framing
from .canvas import SUPERSAMPLE, Color
from .mesh import render_mesh_framed

# B-rep edges between faces whose normals differ by less than this (degrees) are not drawn.
SMOOTH_EDGE_DEG = 12.0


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
    from ..points import mesh_tolerance, tessellate

    tol = mesh_tolerance(solid)
    vertices, faces = tessellate(solid, tol)
    return render_mesh_framed(vertices, faces, edge_polylines(solid, tol), size=size, fit=fit,
                              color=color, supersample=supersample, frame=frame)
