"""Points on the surface of a solid: the clouds that the Chamfer distance and the
generation metrics compare (format.md section 5).

:func:`sample_points` meshes the solid afresh with a chordal tolerance relative to its size
(:func:`mesh_tolerance`), then samples the triangles uniformly by area with
``trimesh.sample.sample_surface`` and its ``seed``: the same solid and seed give the same
points. Units are the solid's (normalised units for a solid built from a vector).
"""

from __future__ import annotations

import numpy as np
import trimesh

from .errors import InvalidSolidError

# Chordal deviation of the mesh as a fraction of the solid's bounding-box diagonal. At 2e-3
# the squared deviation (<= 4e-6 diag^2) is far below the 1e-3 diag^2 scale of the Chamfer
# distances reported; benchmarks/cad_pipeline.py measures the cloud's Chamfer distance to
# clouds of a 20x finer mesh against the sampling noise between two fine clouds.
REL_MESH_TOLERANCE = 2e-3
# Angular deviation (radians) between neighbouring mesh normals on curved faces.
ANGULAR_TOLERANCE = 0.5


def mesh_tolerance(solid, rel: float = REL_MESH_TOLERANCE) -> float:
    """The chordal tolerance for ``solid``: ``rel`` times its bounding-box diagonal."""
    diag = float(solid.bounding_box(optimal=False).diagonal)
    if not diag > 0:
        raise InvalidSolidError("tessellation failed: empty bounding box", _name(solid))
    return rel * diag


def tessellate(solid, tolerance: float | None = None, angular_tolerance: float = ANGULAR_TOLERANCE
               ) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices, (F, 3) int64 triangles of a fresh mesh of ``solid``.

    ``tolerance`` (chordal, in the solid's units) defaults to :func:`mesh_tolerance`. Raises
    InvalidSolidError("tessellation failed") when the mesh has no triangle.
    """
    from .solid import _occ_triangulation

    tol = mesh_tolerance(solid) if tolerance is None else float(tolerance)
    try:
        verts, tris = _occ_triangulation(solid, tol, angular_tolerance)
    except Exception as e:
        raise InvalidSolidError(f"tessellation failed: {type(e).__name__}: {e}", _name(solid)) from e
    if len(tris) == 0:
        raise InvalidSolidError("tessellation failed: no triangles", _name(solid))
    return verts, tris


def to_trimesh(solid, tolerance: float | None = None,
               angular_tolerance: float = ANGULAR_TOLERANCE) -> trimesh.Trimesh:
    """The solid's fresh mesh as a ``trimesh.Trimesh`` (vertices not merged, faces kept)."""
    verts, tris = tessellate(solid, tolerance, angular_tolerance)
    return trimesh.Trimesh(vertices=verts, faces=tris, process=False)


def sample_points(solid, n: int = 2000, seed: int = 0, tolerance: float | None = None,
                  angular_tolerance: float = ANGULAR_TOLERANCE) -> np.ndarray:
    """(n, 3) float64 points uniform (by area) on the surface of ``solid``.

    Deterministic for a given solid, ``n`` and ``seed``. ``tolerance`` is the mesh's chordal
    deviation (default :func:`mesh_tolerance`), ``angular_tolerance`` its angular one
    (radians). Raises InvalidSolidError where the solid has no surface to sample.
    """
    mesh = to_trimesh(solid, tolerance, angular_tolerance)
    if not mesh.area > 0:
        raise InvalidSolidError("tessellation failed: zero surface area", _name(solid))
    points, _ = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(points, dtype=np.float64)


def _name(solid) -> str | None:
    return getattr(solid, "label", None) or None


def sample_points_normals(solid, n: int = 2048, seed: int = 0, tolerance: float | None = None,
                          angular_tolerance: float = ANGULAR_TOLERANCE) -> np.ndarray:
    """(n, 6) float64: points uniform (by area) on the surface of ``solid`` and the unit
    outward normals of the mesh triangles they lie on.

    The points are :func:`sample_points`'s for the same arguments (the same mesh, the same
    draw). Normals are the triangles' (the facet's, not the exact surface's: within the
    angular tolerance on curved faces), oriented outward by the faces' orientation in the
    solid. Raises InvalidSolidError where the solid has no surface to sample.
    """
    mesh = to_trimesh(solid, tolerance, angular_tolerance)
    if not mesh.area > 0:
        raise InvalidSolidError("tessellation failed: zero surface area", _name(solid))
    points, faces = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    tri = mesh.vertices[mesh.faces[faces]]                               # (n, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)   # sampled faces have area > 0
    return np.concatenate([np.asarray(points, np.float64), normals], axis=1)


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
