"""Points on the surface of a solid: the clouds that the Chamfer distance and the
generation metrics compare (format.md section 5).

:func:`sample_points` meshes the solid afresh with a chordal tolerance relative to its size
(:func:`mesh_tolerance`, :mod:`.mesh`), then draws points uniformly by area on the triangles
(numpy, ``numpy.random.default_rng(seed)``): the same solid and seed give the same points.
Units are the solid's (normalised units for a solid built from a vector).
"""

from __future__ import annotations

import numpy as np

from .errors import InvalidSolidError
from .mesh import ANGULAR_TOLERANCE, REL_MESH_TOLERANCE, mesh_tolerance, name_of, triangulate

__all__ = ["ANGULAR_TOLERANCE", "REL_MESH_TOLERANCE", "mesh_tolerance", "tessellate", "to_trimesh",
           "sample_points", "sample_points_normals", "build_and_sample_normals",
           "split_points_normals"]


def tessellate(solid, tolerance: float | None = None, angular_tolerance: float = ANGULAR_TOLERANCE
               ) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices, (F, 3) int64 triangles of a fresh mesh of ``solid``.

    ``tolerance`` (chordal, in the solid's units) defaults to :func:`mesh_tolerance`. Raises
    InvalidSolidError("tessellation failed") when the mesh has no triangle.
    """
    tol = mesh_tolerance(solid) if tolerance is None else float(tolerance)
    try:
        verts, tris = triangulate(solid, tol, angular_tolerance)
    except Exception as e:
        raise InvalidSolidError(f"tessellation failed: {type(e).__name__}: {e}", name_of(solid)) from e
    if len(tris) == 0:
        raise InvalidSolidError("tessellation failed: no triangles", name_of(solid))
    return verts, tris


def to_trimesh(solid, tolerance: float | None = None,
               angular_tolerance: float = ANGULAR_TOLERANCE):
    """The solid's fresh mesh as a ``trimesh.Trimesh`` (vertices not merged, faces kept)."""
    import trimesh

    verts, tris = tessellate(solid, tolerance, angular_tolerance)
    return trimesh.Trimesh(vertices=verts, faces=tris, process=False)


def _draw(solid, n: int, seed: int, tolerance: float | None, angular_tolerance: float):
    """n points uniform by area on a fresh mesh of ``solid``: (points, (n, 3) triangle edge
    cross products of the triangles they lie on).

    Which triangle each point lies on: n independent draws weighted by area, made as their
    counts per triangle (one multinomial draw) in a uniformly random order (one
    permutation), which is the same distribution without a search per point. Where in the
    triangle: barycentric (u, v) uniform in the unit square, folded into the triangle where
    u + v > 1. All from ``numpy.random.default_rng(seed)``.
    """
    verts, tris = tessellate(solid, tolerance, angular_tolerance)
    v0 = verts[tris[:, 0]]
    e1 = verts[tris[:, 1]] - v0
    e2 = verts[tris[:, 2]] - v0
    cross = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
                      e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                      e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
    area = np.sqrt(np.einsum("ij,ij->i", cross, cross))           # twice the areas
    total = float(area.sum())
    if not total > 0 or not np.isfinite(total):
        raise InvalidSolidError("tessellation failed: zero surface area", name_of(solid))
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(int(n), area / total)
    face = np.repeat(np.arange(len(area)), counts)[rng.permutation(int(n))]
    u, v = rng.random((2, int(n)))
    fold = (u + v) > 1.0
    u = np.where(fold, 1.0 - u, u)[:, None]
    v = np.where(fold, 1.0 - v, v)[:, None]
    return v0[face] + u * e1[face] + v * e2[face], cross[face]


def sample_points(solid, n: int = 2000, seed: int = 0, tolerance: float | None = None,
                  angular_tolerance: float = ANGULAR_TOLERANCE) -> np.ndarray:
    """(n, 3) float64 points uniform (by area) on the surface of ``solid``.

    Deterministic for a given solid, ``n`` and ``seed``. ``tolerance`` is the mesh's chordal
    deviation (default :func:`mesh_tolerance`), ``angular_tolerance`` its angular one
    (radians). Raises InvalidSolidError where the solid has no surface to sample.
    """
    return _draw(solid, n, seed, tolerance, angular_tolerance)[0]


def sample_points_normals(solid, n: int = 2048, seed: int = 0, tolerance: float | None = None,
                          angular_tolerance: float = ANGULAR_TOLERANCE) -> np.ndarray:
    """(n, 6) float64: points uniform (by area) on the surface of ``solid`` and the unit
    outward normals of the mesh triangles they lie on.

    The points are :func:`sample_points`'s for the same arguments (the same mesh, the same
    draw). Normals are the triangles' (the facet's, not the exact surface's: within the
    angular tolerance on curved faces), oriented outward by the faces' orientation in the
    solid. Raises InvalidSolidError where the solid has no surface to sample.
    """
    points, cross = _draw(solid, n, seed, tolerance, angular_tolerance)
    normals = cross / np.linalg.norm(cross, axis=1, keepdims=True)   # sampled: area > 0
    return np.concatenate([points, normals], axis=1)


def build_and_sample_normals(item, n_points: int = 2048, seed: int = 0) -> np.ndarray:
    """A job for :func:`deepcad_lit.cad.workers.sample_clouds`: the solid of ``item`` (an
    (N, 17) vector, or a DeepCAD JSON path, normalised as
    :func:`deepcad_lit.cad.workers.build_and_sample` does) sampled with normals, returned as
    (2 * n_points, 3) float32: the points, then their normals (the pool passes (k, 3)
    arrays; :func:`split_points_normals` turns it back into (n_points, 6))."""
    import os

    from .errors import CADFormatError
    from .solid import build_solid

    if isinstance(item, (str, os.PathLike)):
        path = os.fspath(item)
        if not path.endswith(".json"):
            raise CADFormatError("not a .json file", path)
        from .json_io import load_json
        model, name = load_json(path).normalize(), path
    else:
        model, name = np.asarray(item), None
    cloud = sample_points_normals(build_solid(model, name), n_points, seed)
    return np.concatenate([cloud[:, :3], cloud[:, 3:]]).astype(np.float32)


def split_points_normals(stacked: np.ndarray) -> np.ndarray:
    """(2n, 3) points-then-normals (what :func:`build_and_sample_normals` returns) -> (n, 6)."""
    stacked = np.asarray(stacked)
    if stacked.ndim != 2 or stacked.shape[1] != 3 or len(stacked) % 2:
        raise ValueError(f"stacked points and normals of shape {stacked.shape}, "
                         "expected (2n, 3)")
    n = len(stacked) // 2
    return np.concatenate([stacked[:n], stacked[n:]], axis=1)
