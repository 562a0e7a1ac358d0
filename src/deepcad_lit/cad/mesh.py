"""Fresh triangle meshes of solids: what :mod:`.points` samples and :mod:`.render` draws,
and the chordal tolerance :mod:`.solid` writes STL files with. Raw OpenCascade, no build123d
wrapper per node (the module :mod:`.points` and :mod:`.solid` share, so that neither imports
the other for it).

The chordal tolerance is relative to the solid's size (:func:`mesh_tolerance`); the mesh is
made afresh each time (:func:`triangulate` removes any mesh already on the shape), so what was
done to a solid before never changes its mesh. Deterministic: the same solid gives the same
arrays, bit for bit.
"""

from __future__ import annotations

import itertools

import numpy as np
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Tool
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepMesh import (BRepMesh_DelabellaMeshAlgoFactory, BRepMesh_EdgeDiscret,
                          BRepMesh_FaceDiscret, BRepMesh_ModelBuilder, BRepMesh_ModelHealer,
                          BRepMesh_ModelPreProcessor)
from OCP.BRepTools import BRepTools
from OCP.IMeshTools import IMeshTools_Context, IMeshTools_MeshBuilder, IMeshTools_Parameters
from OCP.Message import Message_ProgressRange
from OCP.Poly import Poly_Triangle
from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
from OCP.TopExp import TopExp_Explorer
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS, TopoDS_Shape
from OCP.gp import gp_Pnt

from .errors import InvalidSolidError

# Chordal deviation of the mesh as a fraction of the solid's bounding-box diagonal. At 2e-3
# the squared deviation (<= 4e-6 diag^2) is far below the 1e-3 diag^2 scale of the Chamfer
# distances reported; benchmarks/cad_pipeline.py measures the cloud's Chamfer distance to
# clouds of a 20x finer mesh against the sampling noise between two fine clouds.
REL_MESH_TOLERANCE = 2e-3
# Angular deviation (radians) between neighbouring mesh normals on curved faces.
ANGULAR_TOLERANCE = 0.5


def shape_of(solid):
    """The ``TopoDS_Shape`` of a build123d object (None for an empty one), or the shape
    itself."""
    if solid is None or isinstance(solid, TopoDS_Shape):
        return solid
    return getattr(solid, "_wrapped", None)


def name_of(solid) -> str | None:
    return getattr(solid, "label", None) or None


def box_diagonal(solid) -> float:
    """The diagonal of the (loose, fast) bounding box of ``solid``'s geometry, whatever mesh
    it carries (build123d's ``bounding_box(optimal=False)``, which removes the mesh first);
    0 for an empty one."""
    shape = shape_of(solid)
    if shape is None or shape.IsNull():
        return 0.0
    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box, False)
    if box.IsVoid():
        return 0.0
    return float(np.sqrt(box.SquareExtent()))


def mesh_tolerance(solid, rel: float = REL_MESH_TOLERANCE) -> float:
    """The chordal tolerance for ``solid``: ``rel`` times its bounding-box diagonal."""
    diag = box_diagonal(solid)
    if not diag > 0:
        raise InvalidSolidError("tessellation failed: empty bounding box", name_of(solid))
    return rel * diag


def _fresh_mesh(shape, tolerance: float, angular_tolerance: float) -> None:
    """Mesh ``shape`` afresh on this thread: BRepMesh's own steps (model, edges, the healer that
    refines self-crossing edge discretisations, faces), with the Delabella triangulator for
    the faces (the same nodes as the default Watson, in about 3/4 of its time) and without the
    post-processor, which stores polygons on the edges and deflections that nothing here reads.
    """
    BRepTools.Clean_s(shape)
    ctx = IMeshTools_Context()
    ctx.SetShape(shape)
    p = ctx.ChangeParameters()
    # What BRepMesh_IncrementalMesh(shape, tolerance, False, angular_tolerance, False) sets.
    p.Deflection = p.DeflectionInterior = float(tolerance)
    p.Angle = p.AngleInterior = float(angular_tolerance)
    p.MinSize = max(IMeshTools_Parameters.RelMinSize_s() * float(tolerance), 1e-7)
    p.Relative = p.InParallel = p.CleanModel = False
    ctx.SetModelBuilder(BRepMesh_ModelBuilder())
    ctx.SetEdgeDiscret(BRepMesh_EdgeDiscret())
    ctx.SetModelHealer(BRepMesh_ModelHealer())
    ctx.SetPreProcessor(BRepMesh_ModelPreProcessor())
    ctx.SetFaceDiscret(BRepMesh_FaceDiscret(BRepMesh_DelabellaMeshAlgoFactory()))
    IMeshTools_MeshBuilder(ctx).Perform(Message_ProgressRange())


def triangulate(solid, tolerance: float, angular_tolerance: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 triangles of ``solid`` meshed afresh.

    Any older mesh on the shape is removed first (build123d's ``tessellate`` keeps a finer
    one), the deflection is absolute (``tolerance`` in the solid's units, ``angular_tolerance``
    in radians), on this thread; triangles wind counter-clockwise seen from outside (those of
    reversed faces flipped). Nodes and triangles stream straight into two arrays (OCP has no
    bulk accessor: one call per node and one per triangle).
    """
    shape = shape_of(solid)
    _fresh_mesh(shape, tolerance, angular_tolerance)
    coords, corners = [], []           # per face: iterators over node and triangle tuples
    faces = []                         # per face: (node offset, triangles, reversed, location)
    n_nodes = n_tris = 0
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        explorer.Next()
        loc = TopLoc_Location()
        poly = BRep_Tool.Triangulation_s(face, loc)
        if poly is None:
            continue
        nodes, triangles = poly.NbNodes(), poly.NbTriangles()
        if triangles == 0:
            continue
        coords.append(map(gp_Pnt.Coord, map(poly.Node, range(1, nodes + 1))))
        corners.append(map(Poly_Triangle.Get, map(poly.Triangle, range(1, triangles + 1))))
        faces.append((n_nodes, nodes, triangles, face.Orientation() == TopAbs_REVERSED,
                      None if loc.IsIdentity() else loc.Transformation()))
        n_nodes += nodes
        n_tris += triangles
    if not faces:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    chain = itertools.chain.from_iterable
    verts = np.fromiter(chain(chain(coords)), dtype=np.float64, count=3 * n_nodes).reshape(-1, 3)
    tris = np.fromiter(chain(chain(corners)), dtype=np.int64, count=3 * n_tris).reshape(-1, 3)
    tris -= 1
    k = 0
    for offset, nodes, triangles, reverse, trsf in faces:
        block = tris[k:k + triangles]
        block += offset
        if reverse:
            block[:] = block[:, ::-1].copy()
        if trsf is not None:
            m = np.array([[trsf.Value(r, c) for c in range(1, 5)] for r in range(1, 4)])
            verts[offset:offset + nodes] = verts[offset:offset + nodes] @ m[:, :3].T + m[:, 3]
        k += triangles
    return verts, tris
