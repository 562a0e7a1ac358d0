"""Solids from sequences and vectors, their validity, and STEP / STL files.

:func:`build_solid` turns a :class:`CADSequence` (model units from ``load_json``, or
normalised units from ``CADSequence.from_vector``) or an (N, 17) int vector into a
``build123d.Part``, extrusion by extrusion (format.md section 4):

- the plane is ``ext.plane``; profile coordinates are in its (x, y) frame;
- the loop of largest area (``Profile.outer_index()``) bounds the face, the others are holes;
  lines are lines, arcs go through their start, mid and end points, circles are circles;
- extents, as Onshape made them (checked against Onshape's own bounding boxes by
  ``benchmarks/cad_oracle.py``; see :func:`extent_range`): one-sided ``extent_one`` along the
  normal (negative: against it); symmetric ``extent_one`` on *each* side of the plane; two-sided
  ``extent_one`` along the normal and ``extent_two`` the other way (both sides turn over
  together when ``extent_one`` is negative, where the release keeps ``extent_two`` against the
  normal);
- booleans: new body and join fuse, cut subtracts, intersect keeps the common part; the first
  extrusion starts the body whatever its operation.

Regularised booleans: an extrusion that sweeps no volume (an extent or a profile that
quantisation collapsed to zero) changes nothing when it is fused or cut, and empties the body
when it is intersected; such extrusions are skipped (``skip_degenerate=True``, the default) and
counted in ``part.skipped_extrusions``. The model fails only when nothing is left.

Every failure is an :class:`InvalidSolidError` whose ``reason`` starts with one of
:data:`FAILURE_REASONS` and whose ``source`` names the model; a vector that does not decode
is a ``CADFormatError``.

Speed (``benchmarks/cad_pipeline.py`` measures it against the release's way): the shapes are
made with OpenCascade directly (edges, wires, faces, prisms, booleans on this thread without
history), wrapped as a build123d ``Part`` once at the end. Extrusions that sweep the same
slab (one sketch's profiles extruded together, which the release's format stores as several
extrusions) are united as faces in their plane and extruded once: the same solid as their
prisms fused, without the costly 3D intersections of nearly coincident side faces that
quantisation leaves between neighbouring profiles. Runs of fuses or cuts go to the kernel in
one call. Only the final solid is checked; if it is not valid, the careful way builds it
again (see :func:`build_solid`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence, Union

import numpy as np
from build123d import Face, Part
from build123d import export_step as _b3d_export_step
from build123d import export_stl as _b3d_export_stl
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepAlgoAPI import (BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse,
                             BRepAlgoAPI_Splitter)
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import (BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace,
                                BRepBuilderAPI_MakeVertex, BRepBuilderAPI_MakeWire)
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.BRepLib import BRepLib
from OCP.BRepPrimAPI import BRepPrimAPI_MakePrism
from OCP.Bnd import Bnd_Box
from OCP.GC import GC_MakeArcOfCircle
from OCP.Geom import Geom_Plane
from OCP.GProp import GProp_GProps
from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
from OCP.TopAbs import TopAbs_COMPOUND, TopAbs_EDGE, TopAbs_FACE, TopAbs_SOLID
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Compound
from OCP.collections import List_TopoDS_Shape
from OCP.gp import gp_Ax2, gp_Ax3, gp_Circ, gp_Dir, gp_Pln, gp_Pnt, gp_Vec

from . import macro as M
from .atomic import atomic_path
from .curves import Arc, Circle, Line, Loop
from .errors import CADError, CADFormatError, InvalidSolidError
from .mesh import mesh_tolerance, shape_of
from .plane import SketchPlane
from .sequence import CADSequence, Extrude

# The classified reasons an InvalidSolidError starts with.
FAILURE_REASONS: tuple[str, ...] = (
    "degenerate profile",         # the outer loop (or the region left by the holes) has no area
    "degenerate extrusion",       # an extent of zero length
    "face construction failed",   # the kernel could not make a valid face of the profile
    "extrusion failed",           # the prism builder failed
    "boolean failed",             # a fuse / cut / common raised or gave no shape
    "empty result",               # the body vanished (cut away, empty intersection)
    "BRepCheck invalid",          # BRepCheck_Analyzer finds a defect in the result
    "zero volume",                # valid topology but no volume
    "kernel error",               # anything else the kernel raised
)

# Below this fraction of the profile's size two points are one and a curve has no length
# (quantised vectors repeat points; JSON loops close to ~1e-8 of their size) ...
REL_POINT_TOL = 1e-7
# ... and below this absolute length too (OpenCascade's Precision::Confusion is 1e-7: an
# edge shorter than that cannot be made).
ABS_POINT_TOL = 1e-6
# A loop whose area is below this fraction of its profile's box has none.
REL_AREA_TOL = 1e-10
# A solid whose volume is below this fraction of its box's volume has none.
REL_VOLUME_TOL = 1e-12

SolidInput = Union[CADSequence, np.ndarray, Sequence[Sequence[int]]]


class _NoVolume(InvalidSolidError):
    """An extrusion that sweeps no volume (regularised booleans may skip it)."""


def _fail(reason: str, name: str | None, detail: str = "", cls=InvalidSolidError) -> InvalidSolidError:
    return cls(f"{reason}: {detail}" if detail else reason, name)


# --- the record of a construction ----------------------------------------------------------
# What :func:`construct` did, step by step, in plain data, so that
# :mod:`deepcad_lit.cad.code` can write it down as a script that makes the same calls.

@dataclass
class LoopRecord:
    """One loop a face was bounded by: its cleaned curves (plane coordinates), whether it is
    the outer loop, and whether its wire was run the other way (the boundary runs
    counter-clockwise about the normal, the holes clockwise)."""

    curves: list
    outer: bool
    reversed: bool


@dataclass
class SweepRecord:
    """One extrusion that sweeps volume: its index in the sequence, its boolean (``fuse``,
    ``cut``, ``common``), the offsets ``lo`` .. ``hi`` along its plane's normal (the face is
    made at ``lo``), its loops, and the faces the region was filled with where the loops'
    face was invalid (careful build only; None otherwise)."""

    index: int
    kind: str
    lo: float
    hi: float
    plane: SketchPlane
    loops: list[LoopRecord] = field(default_factory=list)
    dropped_loops: int = 0              # holes of no area, left out
    filled: list | None = None          # TopoDS faces of :func:`_filled_region`
    tol: float = 0.0                    # the point tolerance of its profile


@dataclass
class Construction:
    """How a solid was built: ``careful`` (one prism and one boolean at a time, each result
    unified) or not; the sweeps; the extrusions of no volume skipped; and the ``steps``:
    (kind, groups), each group the sweeps (positions in ``sweeps``) whose faces were united
    and extruded together. The first step starts the body (module doc of :func:`build_solid`)."""

    careful: bool
    sweeps: list[SweepRecord]
    skipped: list[int]
    steps: list[tuple[str, list[list[int]]]]
    sequence: CADSequence | None = None       # the model built


# --- profiles ------------------------------------------------------------------------

def _length(v: np.ndarray) -> float:
    return float(math.hypot(v[0], v[1]))


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _merge_collinear_lines(curves: list, tol: float) -> list:
    """Merge consecutive collinear lines into one.

    This also removes spikes: a line that doubles back on the previous one (a sliver of no
    area, as quantisation makes of a thin slot) only shortens it, or both vanish; the caller
    re-chains the ends.
    """
    changed = True
    while changed and len(curves) > 2:
        changed = False
        n = len(curves)
        for k in range(n):
            a, b = curves[k], curves[(k + 1) % n]
            if not (isinstance(a, Line) and isinstance(b, Line)):
                continue
            u, v = a.end - a.start, b.end - b.start
            if abs(_cross(u, v)) > tol * max(_length(u), _length(v)):
                continue                                  # not collinear
            merged = [Line(a.start, b.end)] if _length(b.end - a.start) > tol else []
            curves = (curves[:k] + merged + curves[k + 2:] if k + 1 < n
                      else merged + curves[1:n - 1])
            changed = True
            break
    return curves


def _with_start(c: Line | Arc, start: np.ndarray) -> Line | Arc:
    if isinstance(c, Line):
        return Line(start, c.end)
    return Arc(start, c.end, c.center, c.radius, c.sweep, c.ccw)


def _clean_loop(loop: Loop, tol: float) -> list[Line | Arc | Circle]:
    """The loop's curves with zero-length ones dropped and ends snapped into one chain.

    Each curve then starts at the very point object where the previous one ends (the kernel
    joins edges by their vertices), an arc too flat to have a circle becomes its chord, and
    collinear lines are merged (see :func:`_merge_collinear_lines`).
    """
    if len(loop.curves) == 1 and isinstance(loop.curves[0], Circle):
        c = loop.curves[0]
        return [c] if c.radius > tol else []
    kept = [c for c in loop.curves if _length(c.end - c.start) > tol]
    out: list[Line | Arc] = []
    for k, c in enumerate(kept):
        start, end = kept[k - 1].end, c.end     # k = 0: the loop closes on the last end
        if isinstance(c, Arc):
            mid, chord = c.mid, end - start
            if abs(_cross(chord, mid - start)) / _length(chord) > tol:     # sagitta
                out.append(Arc(start, end, c.center, c.radius, c.sweep, c.ccw))
                continue
        out.append(Line(start, end))
    out = _merge_collinear_lines(out, tol)
    # re-chain: every start is the previous end, the same object
    for k in range(len(out)):
        if out[k].start is not out[k - 1].end:
            out[k] = _with_start(out[k], out[k - 1].end)
    return out




def _pnt(xyz) -> gp_Pnt:
    return gp_Pnt(float(xyz[0]), float(xyz[1]), float(xyz[2]))


def _edges(curves: list[Line | Arc | Circle], plane: SketchPlane) -> list:
    """TopoDS edges in world space for one cleaned loop, in the loop's own order; consecutive
    edges share their vertex (one vertex per 2D point object), so that the wire joins them as
    they are instead of searching for and merging coincident vertices (which costs time and
    leaves last-bit noise that depends on the memory layout)."""
    if len(curves) == 1 and isinstance(curves[0], Circle):
        c = curves[0]
        axes = gp_Ax2(_pnt(plane.to_world(c.center)), gp_Dir(*plane.normal), gp_Dir(*plane.x_axis))
        return [BRepBuilderAPI_MakeEdge(gp_Circ(axes, float(c.radius))).Edge()]
    index: dict[int, int] = {}
    flat: list[np.ndarray] = []
    for c in curves:
        for p in (c.start, c.end):
            if id(p) not in index:
                index[id(p)] = len(flat)
                flat.append(p)
    mids = [c.mid for c in curves if isinstance(c, Arc)]
    world = plane.to_world(np.array(flat + mids, dtype=np.float64).reshape(-1, 2))
    pts = [gp_Pnt(*xyz) for xyz in world.tolist()]
    vertices = [BRepBuilderAPI_MakeVertex(p).Vertex() for p in pts[:len(flat)]]
    out, m = [], len(flat)
    for c in curves:
        i, j = index[id(c.start)], index[id(c.end)]
        if isinstance(c, Line):
            out.append(BRepBuilderAPI_MakeEdge(vertices[i], vertices[j]).Edge())
        else:
            arc = GC_MakeArcOfCircle(pts[i], pts[m], pts[j]).Value()
            out.append(BRepBuilderAPI_MakeEdge(arc, vertices[i], vertices[j]).Edge())
            m += 1
    return out


def _wire(edges: list):
    """The wire of edges given in order, each sharing its start vertex with the previous end."""
    maker = BRepBuilderAPI_MakeWire()
    for e in edges:
        maker.Add(e)
        if not maker.IsDone():
            raise ValueError(f"BRepBuilderAPI_MakeWire error {maker.Error()}")
    return maker.Wire()


def _planar_face(plane: SketchPlane, outer, holes: list):
    """The face on ``plane`` bounded by the wire ``outer`` with ``holes`` (oriented already).

    build123d's ``Face(outer, holes)`` re-derives the plane and runs ShapeFix on every wire
    and face, which is slow and for some hole layouts returns no face at all; here the plane is
    known and the wires are oriented, so the face is made directly.
    """
    pln = gp_Pln(gp_Ax3(_pnt(plane.origin), gp_Dir(*plane.normal), gp_Dir(*plane.x_axis)))
    maker = BRepBuilderAPI_MakeFace(pln, outer, False)      # the wires are oriented already
    for h in holes:
        maker.Add(h)
    if not maker.IsDone():
        raise ValueError(f"BRepBuilderAPI_MakeFace error {maker.Error()}")
    return maker.Face()


def _profile_faces(ext: Extrude, plane: SketchPlane, name: str | None,
                   strict: bool = False, record: SweepRecord | None = None) -> list:
    """The region of one extrusion's profile on ``plane``: the outer loop minus the holes.

    One face normally. With ``strict``, where that face is invalid (holes that touch or cross
    the outer loop, a boundary that overlaps or crosses itself -- quantisation makes both),
    the region is filled instead (:func:`_filled_region`), possibly as several faces. Without
    ``strict`` the face goes on unchecked: a boundary that barely crosses itself (an arc over
    its tangent line) mostly still fuses into a valid body, :func:`check_solid` judges the
    final solid, and an invalid one is built again the strict way. Raises ``_NoVolume`` for a
    region of no area, InvalidSolidError("face construction failed") where the kernel cannot
    make it.
    """
    profile = ext.profile
    if not profile.loops:
        raise _fail("degenerate profile", name, "profile without loops", _NoVolume)
    size = float(ext.sketch_size)         # the profile's extent from its start point
    tol = max(REL_POINT_TOL * size, ABS_POINT_TOL)
    if record is not None:
        record.tol = tol
    outer_k = profile.outer_index()
    outer, holes, loops = None, [], []
    for k, lp in enumerate(profile.loops):
        curves = _clean_loop(lp, tol)
        area = Loop(curves).signed_area() if curves else 0.0
        if abs(area) <= max(REL_AREA_TOL * size * size, tol * tol):
            if k == outer_k:
                raise _fail("degenerate profile", name, "outer loop has no area", _NoVolume)
            if record is not None:
                record.dropped_loops += 1
            continue                      # a hole of no area removes nothing
        try:
            wire = _wire(_edges(curves, plane))
        except Exception as e:            # GC_MakeArcOfCircle / MakeEdge raise bare OCCT errors
            raise _fail("face construction failed", name, f"edges: {type(e).__name__}: {e}") from e
        # The boundary runs counter-clockwise about the normal, the holes clockwise.
        flip = (area < 0) == (k == outer_k)
        if flip:
            wire = TopoDS.Wire(wire.Reversed())
        if record is not None:
            record.loops.append(LoopRecord(curves, k == outer_k, flip))
        if k == outer_k:
            outer = wire
        else:
            holes.append(wire)
        loops.append((k == outer_k, curves))
    try:
        face = _planar_face(plane, outer, holes)
    except Exception as e:
        raise _fail("face construction failed", name, f"{type(e).__name__}: {e}") from e
    if not strict or _is_valid(face):
        return [face]
    try:
        faces = _filled_region(plane, loops, tol)
    except Exception as e:
        raise _fail("face construction failed", name, f"fill: {type(e).__name__}: {e}") from e
    if not faces:
        raise _fail("degenerate profile", name, "the holes cover the whole region", _NoVolume)
    if record is not None:
        record.filled = faces
    return faces


def _polyline(curves: list[Line | Arc | Circle], n_arc: int = 48) -> np.ndarray:
    """(k, 2) points along a loop (arcs and circles sampled), for winding numbers."""
    pts = []
    for c in curves:
        if isinstance(c, Circle):
            t = np.linspace(0, 2 * np.pi, 4 * n_arc, endpoint=False)
            return c.center + c.radius * np.stack([np.cos(t), np.sin(t)], 1)
        pts.append(c.start)
        if isinstance(c, Arc):
            a0 = math.atan2(c.start[1] - c.center[1], c.start[0] - c.center[0])
            sweep = c.sweep if c.ccw else -c.sweep
            t = a0 + sweep * np.arange(1, n_arc) / n_arc
            pts.extend(c.center + c.radius * np.stack([np.cos(t), np.sin(t)], 1))
    return np.asarray(pts, dtype=np.float64)


def _winding(point: np.ndarray, poly: np.ndarray) -> int:
    """The winding number of the closed polyline ``poly`` about ``point``."""
    d = poly - point
    nxt = np.roll(d, -1, axis=0)
    up = (d[:, 1] <= 0) & (nxt[:, 1] > 0)
    down = (d[:, 1] > 0) & (nxt[:, 1] <= 0)
    side = d[:, 0] * nxt[:, 1] - nxt[:, 0] * d[:, 1]
    return int(np.sum(up & (side > 0)) - np.sum(down & (side < 0)))


def _filled_region(plane: SketchPlane, loops: list[tuple[bool, list]], tol: float) -> list:
    """The profile's region, robust to any loop layout: a rectangle on the plane is split by
    every edge of every loop, and a piece is kept where the outer loop winds about it and no
    hole does (the nonzero rule). Overlapping, self-crossing and touching loops all come out
    as the region they enclose. The kept pieces are merged into as few faces as possible.
    """
    polys = [(is_outer, _polyline(curves)) for is_outer, curves in loops]
    allpts = np.concatenate([p for _, p in polys])
    lo, hi = allpts.min(0), allpts.max(0)
    margin = 0.05 * float(np.max(hi - lo)) + 10 * tol
    lo, hi = lo - margin, hi + margin
    corners = [np.array(p) for p in ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1]))]
    rect = _planar_face(plane, _wire(_edges([Line(corners[k - 1], corners[k]) for k in range(4)],
                                             plane)), [])
    edges = [e for _, curves in loops for e in _edges(curves, plane)]
    kept = []
    for piece in map(Face, _split(rect, edges)):
        # A point inside the piece: the centre of its largest triangle (a coarse mesh will do).
        try:
            verts, tris = piece.tessellate(0.1 * piece.bounding_box(optimal=False).diagonal, 0.5)
        except Exception:                 # a sliver the mesher cannot triangulate
            continue
        if not tris:
            continue
        xyz = np.array([[v.X, v.Y, v.Z] for v in verts]) - plane.origin
        uv = xyz @ np.stack([plane.x_axis, plane.y_axis], 1)
        t = uv[np.asarray(tris)]                                     # (n, 3, 2)
        u, v = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        areas = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        uv = t[int(np.argmax(areas))].mean(0)
        inside_outer = any(_winding(uv, p) != 0 for is_outer, p in polys if is_outer)
        if inside_outer and all(_winding(uv, p) == 0 for is_outer, p in polys if not is_outer):
            kept.append(piece)
    if len(kept) > 1:
        kept = list(kept[0].fuse(*kept[1:]).clean().faces())
    return [f.wrapped for f in kept]


# --- extrusions and booleans -----------------------------------------------------------

def extent_range(ext: Extrude) -> tuple[float, float]:
    """(start, end) offsets along the plane normal that an extrusion spans, start < end
    unless it is degenerate.

    Symmetric is ``extent_one`` on *each* side, the release's reading too: with it 68 of the
    77 symmetric models of cad_json/0001 match Onshape's box, with ``extent_one`` in total 11
    (benchmarks/cad_oracle.py). Two-sided: ``extent_one`` along the normal, ``extent_two`` the
    other way; a negative ``extent_one`` (Onshape's "opposite direction") turns both sides
    over, as Onshape defines the second side against the first. The release instead always
    puts ``extent_two`` against the normal ([min(e1, -e2), 0] when e1 < 0); Onshape's boxes of
    the 7 models concerned do not tell the two apart. Putting ``extent_two`` against the
    normal *and* ``extent_one`` along it ([-e2, e1]) is refuted: it sweeps nothing for e1 = -e2,
    where Onshape's boxes show material.
    """
    e1, e2 = float(ext.extent_one), float(ext.extent_two)
    if ext.extent_type == M.SYMMETRIC:
        return -abs(e1), abs(e1)
    if ext.extent_type == M.TWO_SIDED:
        return (-e2, e1) if e1 >= 0 else (e1, e2)
    return (0.0, e1) if e1 >= 0 else (e1, 0.0)


_FUSE, _CUT, _COMMON = "fuse", "cut", "common"
_BOOLEAN = {M.NEW_BODY: _FUSE, M.JOIN: _FUSE, M.CUT: _CUT, M.INTERSECT: _COMMON}


class _Sweep:
    """One extrusion before its boolean: its profile faces on the plane where the sweep
    starts, and the sweep vector (the plane normal times the extent's length)."""

    def __init__(self, kind: str, faces: list, normal: np.ndarray, start: float, length: float,
                 record: SweepRecord | None = None):
        self.kind, self.faces = kind, faces
        self.normal, self.start, self.length = normal, start, length
        self.record = record

    def same_slab(self, other: "_Sweep") -> bool:
        """Whether both sweep the same slab: the same start plane, direction and length."""
        scale = 1e-9 * max(1.0, abs(self.start), abs(self.length))
        return (float(np.max(np.abs(self.normal - other.normal))) <= 1e-12
                and abs(self.start - other.start) <= scale
                and abs(self.length - other.length) <= scale)

    def prisms(self, faces: list | None = None) -> list:
        vec = gp_Vec(*(self.normal * self.length).tolist())
        out = [BRepPrimAPI_MakePrism(f, vec).Shape() for f in (self.faces if faces is None else faces)]
        for p in out:
            _store_plane_pcurves(p)
        return out


def _sweep(ext: Extrude, kind: str, name: str | None, strict: bool, index: int = 0) -> _Sweep:
    lo, hi = extent_range(ext)
    plane = ext.plane
    if hi - lo <= max(REL_POINT_TOL * float(ext.sketch_size), ABS_POINT_TOL):
        raise _fail("degenerate extrusion", name, f"extent from {lo:.3g} to {hi:.3g}", _NoVolume)
    # The face is made where the sweep starts, so one prism spans both sides of the plane.
    origin = plane.origin + lo * plane.normal
    start = SketchPlane(origin, plane.x_axis, plane.y_axis, plane.normal)
    record = SweepRecord(index, kind, lo, hi, plane)
    faces = _profile_faces(ext, start, name, strict, record)
    return _Sweep(kind, faces, np.asarray(plane.normal, dtype=np.float64),
                  float(np.dot(plane.normal, origin)), hi - lo, record)


def _united_faces(faces: list) -> list:
    """Coplanar faces united into as few faces as possible (a boolean in their plane)."""
    if len(faces) == 1:
        return faces
    shape = _boolean(_FUSE, faces[0], faces[1:])
    unify = ShapeUpgrade_UnifySameDomain(shape, True, True, True)
    unify.AllowInternalEdges(False)
    unify.Build()
    return _subshapes(unify.Shape(), TopAbs_FACE)


def _apply(body, kind: str, tools: list, name: str | None, unify: bool):
    """``body`` fused with, cut by, or intersected with ``tools`` (one kernel call)."""
    try:
        out = _boolean(kind, body, tools)
        if unify:
            out = _unified(out)
    except Exception as e:
        raise _fail("boolean failed", name, f"{kind}: {type(e).__name__}: {e}") from e
    if out is None or out.IsNull():
        raise _fail("boolean failed", name, f"{kind}: no shape")
    if not _subshapes(out, TopAbs_SOLID):
        raise _fail("empty result", name, f"{kind} left no solid")
    return out


def _as_sequence(seq_or_vec: SolidInput, name: str | None) -> CADSequence:
    if isinstance(seq_or_vec, CADSequence):
        return seq_or_vec
    try:
        return CADSequence.from_vector(np.asarray(seq_or_vec), name)
    except CADError:
        raise
    except Exception as e:            # whatever the decoder trips on is still a format error
        raise CADFormatError(f"vector does not decode ({type(e).__name__}: {e})", name) from e


def build_solid(seq_or_vec: SolidInput, name: str | None = None, *,
                skip_degenerate: bool = True) -> Part:
    """The solid of a sequence, or of an (N, 17) int vector (padding allowed).

    Units are the input's: model units for a sequence from ``load_json``, normalised units
    for a vector. ``name`` names the model in errors (default: ``seq.name``). The result has
    passed :func:`check_solid`; ``part.skipped_extrusions`` counts the extrusions of no volume
    that were skipped (``skip_degenerate=False``: such an extrusion fails the model instead).

    The fast way first: consecutive extrusions that sweep the same slab are united in their
    plane and extruded once, consecutive fuses (or cuts) go to the kernel in one call
    (fusing or cutting several tools at once is the same as one after another), faces
    unchecked, and only the final solid is checked. Only if that is not a valid solid, the
    careful way: one extrusion and one boolean at a time, every face checked and refilled
    where invalid, same-domain faces merged after each boolean. Deterministic.

    Raises InvalidSolidError (a classified reason, naming the model) or CADFormatError (a
    vector that does not decode).
    """
    return construct(seq_or_vec, name, skip_degenerate=skip_degenerate)[0]


def construct(seq_or_vec: SolidInput, name: str | None = None, *,
              skip_degenerate: bool = True) -> tuple[Part, Construction]:
    """:func:`build_solid`'s solid and the :class:`Construction` that made it (the one path
    both take); raises as build_solid does."""
    seq = _as_sequence(seq_or_vec, name)
    name = name or seq.name
    if not seq.extrudes:
        raise _fail("empty result", name, "no extrusion")
    try:
        return _build(seq, name, skip_degenerate, careful=False)
    except _NoVolume:
        raise
    except InvalidSolidError:
        return _build(seq, name, skip_degenerate, careful=True)


def _sweeps(seq: CADSequence, name: str | None, skip_degenerate: bool, careful: bool
            ) -> tuple[list[_Sweep], list[int]]:
    """The sweeps of the extrusions that have volume, and the indices of those skipped."""
    sweeps: list[_Sweep] = []
    skipped: list[InvalidSolidError] = []
    skipped_at: list[int] = []
    for index, ext in enumerate(seq.extrudes):
        kind = _BOOLEAN.get(int(ext.operation))
        if kind is None:
            raise _fail("boolean failed", name, f"unknown operation {ext.operation}")
        try:
            sweeps.append(_sweep(ext, kind, name, strict=careful, index=index))
        except _NoVolume as e:
            if not skip_degenerate or (kind == _COMMON and sweeps):
                raise
            skipped.append(e)
            skipped_at.append(index)
    if not sweeps:
        raise skipped[0]
    return sweeps, skipped_at


def _steps_fast(sweeps: list[_Sweep]) -> tuple[list[tuple[str, list]], float | None,
                                               list[tuple[str, list[list[int]]]]]:
    """(kind, solids) steps, the first of which starts the body: sweeps of the same slab and
    the same kind united as faces first (the first sweep counts as a fuse: it starts the
    body), then consecutive fuses (or cuts) merged into one step. Also the volume of the
    body where it is one prism (its face's area times its length; None otherwise), and the
    steps' plan: (kind, the sweeps of each group)."""
    groups: list[tuple[str, _Sweep, list, list[int]]] = []
    for k, s in enumerate(sweeps):
        kind = _FUSE if k == 0 else s.kind
        if groups and kind != _COMMON and groups[-1][0] == kind and groups[-1][1].same_slab(s):
            groups[-1][2].extend(s.faces)
            groups[-1][3].append(k)
        else:
            groups.append((kind, s, list(s.faces), [k]))
    steps: list[tuple[str, list]] = []
    plan: list[tuple[str, list[list[int]]]] = []
    volume = None
    for kind, s, faces, members in groups:
        faces = _united_faces(faces)
        if len(groups) == 1 and len(faces) == 1:
            volume = _area(faces[0]) * s.length
        solids = s.prisms(faces)
        if steps and kind != _COMMON and steps[-1][0] == kind:
            steps[-1][1].extend(solids)
            plan[-1][1].append(members)
        else:
            steps.append((kind, solids))
            plan.append((kind, [members]))
    return steps, volume, plan


def _build(seq: CADSequence, name: str | None, skip_degenerate: bool, careful: bool
           ) -> tuple[Part, Construction]:
    try:
        sweeps, skipped = _sweeps(seq, name, skip_degenerate, careful)
        volume = None                             # unless known, computed by the check
        if careful:
            plan = [(_FUSE if k == 0 else s.kind, [[k]]) for k, s in enumerate(sweeps)]
            steps = [(s.kind, s.prisms()) for s in sweeps]
            first = steps.pop(0)[1]
            body = first[0] if len(first) == 1 else _compound(first)   # a region filled as pieces
        else:
            steps, volume, plan = _steps_fast(sweeps)
            first = steps.pop(0)[1]
            body = first[0]
            if len(first) > 1:                    # the rest of the first run fuses with it
                steps.insert(0, (_FUSE, first[1:]))
        for kind, tools in steps:
            body = _apply(body, kind, tools, name, unify=careful)
    except CADError:
        raise
    except Exception as e:           # whatever else the kernel raises: still one model's error
        raise _fail("kernel error", name, f"{type(e).__name__}: {e}") from e
    part = _part(body)
    part.skipped_extrusions = len(skipped)
    record = Construction(careful, [s.record for s in sweeps], skipped, plan, seq)
    return _check(part, name, volume), record


def check_solid(part, name: str | None = None):
    """``part`` itself if it is a valid solid of positive volume, else InvalidSolidError.

    Valid: at least one solid, BRepCheck_Analyzer finds no defect, and the volume is positive
    (above ``REL_VOLUME_TOL`` of its bounding box's).
    """
    return _check(part, name)


def _check(part, name: str | None, volume: float | None = None):
    """:func:`check_solid`, with the volume given where it is known (a prism's: its face's
    area times its length, which agrees with the integrated volume to ~1e-9 and costs a
    fifth of it)."""
    shape = shape_of(part)
    solids = _subshapes(shape, TopAbs_SOLID) if shape is not None and not shape.IsNull() else []
    if not solids:
        raise _fail("empty result", name, "no solid")
    try:
        valid = _is_valid(shape)
    except Exception as e:
        raise _fail("BRepCheck invalid", name, f"analyzer raised {type(e).__name__}") from e
    if not valid:
        raise _fail("BRepCheck invalid", name)
    if volume is None:
        volume = sum(_volume(s) for s in solids)
    box_volume = _box_volume(shape)
    if not math.isfinite(volume) or volume <= 0 or volume <= REL_VOLUME_TOL * box_volume:
        raise _fail("zero volume", name, f"volume {volume:.3g}")
    return part


def failure_kind(err: BaseException) -> str:
    """The classified reason of an error from :func:`build_solid` (for tallies)."""
    if isinstance(err, InvalidSolidError):
        return next((r for r in FAILURE_REASONS if err.reason.startswith(r)), "kernel error")
    if isinstance(err, CADFormatError):
        return "format error"
    return type(err).__name__


# --- files -----------------------------------------------------------------------------

def _atomic_write(path, write) -> Path:
    """Run ``write(tmp)`` on a temp file beside ``path``, then move it into place."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if write(tmp) is False:                 # build123d's exporters return False on failure
            raise OSError(f"cannot write {path}")
    return path


def export_step(solid, path) -> Path:
    """Write ``solid`` as a STEP file at ``path`` (atomically); returns the path."""
    return _atomic_write(path, lambda tmp: _b3d_export_step(solid, tmp))


def export_stl(solid, path, tolerance: float | None = None, angular_tolerance: float = 0.2) -> Path:
    """Write ``solid`` as a binary STL file at ``path`` (atomically); returns the path.

    ``tolerance`` is the chordal deviation in the solid's units; default
    :func:`deepcad_lit.cad.mesh.mesh_tolerance` (the one the point sampler uses).
    """
    tol = mesh_tolerance(solid) if tolerance is None else tolerance
    return _atomic_write(path, lambda tmp: _b3d_export_stl(solid, tmp, tolerance=tol,
                                                           angular_tolerance=angular_tolerance))


# --- raw OpenCascade helpers -----------------------------------------------------------

_BOOLEAN_OPS = {_FUSE: BRepAlgoAPI_Fuse, _CUT: BRepAlgoAPI_Cut, _COMMON: BRepAlgoAPI_Common}


def _shape_list(shapes) -> List_TopoDS_Shape:
    out = List_TopoDS_Shape()
    for s in shapes:
        out.Append(s)
    return out


def _boolean(kind: str, body, tools: list):
    """``body`` fused with / cut by / intersected with ``tools`` (several tools: their union):
    one kernel call on this thread, without the history records build123d keeps (its
    operators also start a thread pool; together ~10% of the build time)."""
    op = _BOOLEAN_OPS[kind]()
    op.SetArguments(_shape_list([body]))
    op.SetTools(_shape_list(tools))
    op.SetRunParallel(False)
    op.SetToFillHistory(False)
    op.SetCheckInverted(False)          # the arguments are prisms and boolean results
    op.Build()
    if not op.IsDone():
        raise ValueError(f"{kind} not done")
    return op.Shape()


def _unified(shape):
    """Faces and edges a boolean left split on one surface merged (as build123d's operators
    do after every boolean: fewer faces for the next boolean and the mesh)."""
    unify = ShapeUpgrade_UnifySameDomain(shape, True, True, True)
    unify.AllowInternalEdges(False)
    unify.Build()
    return unify.Shape()


def _store_plane_pcurves(shape) -> None:
    """Store the 2D curve of every edge on every planar face of ``shape`` (OpenCascade
    otherwise projects it afresh each time a boolean, the validity check or the mesher asks:
    a large share of their time). Stored once, the same curve; tolerances unchanged."""
    faces = TopExp_Explorer(shape, TopAbs_FACE)
    while faces.More():
        face = TopoDS.Face(faces.Current())
        faces.Next()
        if not isinstance(BRep_Tool.Surface_s(face), Geom_Plane):
            continue
        edges = TopExp_Explorer(face, TopAbs_EDGE)
        while edges.More():
            BRepLib.BuildPCurveForEdgeOnPlane_s(TopoDS.Edge(edges.Current()), face)
            edges.Next()


def _subshapes(shape, kind) -> list:
    out, explorer = [], TopExp_Explorer(shape, kind)
    while explorer.More():
        out.append(explorer.Current())
        explorer.Next()
    return out


def _compound(shapes: list) -> TopoDS_Compound:
    comp, builder = TopoDS_Compound(), BRep_Builder()
    builder.MakeCompound(comp)
    for s in shapes:
        builder.Add(comp, s)
    return comp


def _part(shape) -> Part:
    """The build123d Part of a solid or a compound of them."""
    if shape.ShapeType() == TopAbs_COMPOUND:
        return Part(TopoDS.Compound(shape))
    if shape.ShapeType() == TopAbs_SOLID:
        return Part(_compound([shape]))
    raise ValueError(f"a shape of type {shape.ShapeType()} is no solid")


def _split(face, edges: list) -> list:
    """The pieces of ``face`` cut by ``edges`` (all in its plane)."""
    splitter = BRepAlgoAPI_Splitter()
    splitter.SetArguments(_shape_list([face]))
    splitter.SetTools(_shape_list(edges))
    splitter.SetRunParallel(False)
    splitter.Build()
    if not splitter.IsDone():
        raise ValueError("BRepAlgoAPI_Splitter failed")
    return [TopoDS.Face(f) for f in _subshapes(splitter.Shape(), TopAbs_FACE)]


def _is_valid(shape) -> bool:
    """BRepCheck_Analyzer on this thread (build123d's ``is_valid`` asks for a thread pool)."""
    return bool(BRepCheck_Analyzer(shape_of(shape)).IsValid())


def _volume(solid) -> float:
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(solid, props)
    return float(props.Mass())


def _area(face) -> float:
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props)
    return float(props.Mass())


def _box_volume(shape) -> float:
    """The volume of a bounding box of ``shape`` from its edges (loose: only the scale of the
    zero-volume test depends on it)."""
    box = Bnd_Box()
    BRepBndLib.AddClose_s(shape, box)
    if box.IsVoid():
        return 0.0
    lo, hi = box.CornerMin(), box.CornerMax()
    return max((hi.X() - lo.X()) * (hi.Y() - lo.Y()) * (hi.Z() - lo.Z()), 0.0)
