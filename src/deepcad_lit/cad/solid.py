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
is a ``CADFormatError``. Shapes are build123d objects (edges, wires, faces, prisms, ``Part``);
the raw OpenCascade calls are gathered in the ``_occ_*`` helpers at the end of this module,
each where build123d has no such call: a face on a known plane from oriented wires, a boolean
on one thread without history records (build123d's operators start a thread pool and record
the history of every sub-shape, ~10% of the build time), a face split by edges, a
single-threaded validity check, a fresh mesh with absolute deflection.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence, Union

import numpy as np
from build123d import Edge, Face, Part, Plane, Solid, Vector, Wire
from build123d import export_step as _b3d_export_step
from build123d import export_stl as _b3d_export_stl

from . import macro as M
from .atomic import atomic_path
from .curves import Arc, Circle, Line, Loop
from .errors import CADError, CADFormatError, InvalidSolidError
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


def _edges(curves: list[Line | Arc | Circle], plane: SketchPlane) -> list[Edge]:
    """build123d edges in world space for one cleaned loop, in the loop's own order."""
    if len(curves) == 1 and isinstance(curves[0], Circle):
        c = curves[0]
        circle_plane = Plane(origin=tuple(plane.to_world(c.center)), x_dir=tuple(plane.x_axis),
                             z_dir=tuple(plane.normal))
        return [Edge.make_circle(float(c.radius), circle_plane)]
    world: dict[int, tuple] = {}     # one world point per 2D point object: shared ends agree
    for c in curves:
        for p in (c.start, c.end):
            if id(p) not in world:
                world[id(p)] = tuple(plane.to_world(p))
    return [Edge.make_line(world[id(c.start)], world[id(c.end)]) if isinstance(c, Line) else
            Edge.make_three_point_arc(world[id(c.start)], tuple(plane.to_world(c.mid)),
                                      world[id(c.end)])
            for c in curves]


def _profile_faces(ext: Extrude, plane: SketchPlane, name: str | None,
                   strict: bool = False) -> list[Face]:
    """The region of one extrusion's profile on ``plane``: the outer loop minus the holes.

    One face normally. Where that face is invalid (holes that touch or cross the outer loop,
    or, with ``strict``, a boundary that overlaps or crosses itself -- quantisation makes
    both), the region is filled instead (:func:`_filled_region`), possibly as several faces.
    Without ``strict`` a face without holes goes on unchecked: a boundary that barely crosses
    itself (an arc over its tangent line) mostly still fuses into a valid body, and
    :func:`check_solid` judges the result. Raises ``_NoVolume`` for a region of no area,
    InvalidSolidError("face construction failed") where the kernel cannot make it.
    """
    profile = ext.profile
    if not profile.loops:
        raise _fail("degenerate profile", name, "profile without loops", _NoVolume)
    size = float(ext.sketch_size)         # the profile's extent from its start point
    tol = max(REL_POINT_TOL * size, ABS_POINT_TOL)
    outer_k = profile.outer_index()
    outer, holes, loops = None, [], []
    for k, lp in enumerate(profile.loops):
        curves = _clean_loop(lp, tol)
        area = Loop(curves).signed_area() if curves else 0.0
        if abs(area) <= max(REL_AREA_TOL * size * size, tol * tol):
            if k == outer_k:
                raise _fail("degenerate profile", name, "outer loop has no area", _NoVolume)
            continue                      # a hole of no area removes nothing
        try:
            wire = Wire(_edges(curves, plane))
        except Exception as e:            # GC_MakeArcOfCircle / MakeEdge raise bare OCCT errors
            raise _fail("face construction failed", name, f"edges: {type(e).__name__}: {e}") from e
        # The boundary runs counter-clockwise about the normal, the holes clockwise.
        if (area < 0) == (k == outer_k):
            wire = _occ_reversed(wire)
        if k == outer_k:
            outer = wire
        else:
            holes.append(wire)
        loops.append((k == outer_k, curves))
    try:
        face = _occ_planar_face(plane, outer, holes)
    except Exception as e:
        raise _fail("face construction failed", name, f"{type(e).__name__}: {e}") from e
    if (not holes and not strict) or _occ_is_valid(face):
        return [face]
    try:
        faces = _filled_region(plane, loops, tol)
    except Exception as e:
        if strict:
            raise _fail("face construction failed", name, f"fill: {type(e).__name__}: {e}") from e
        return [face]
    if not faces:
        raise _fail("degenerate profile", name, "the holes cover the whole region", _NoVolume)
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


def _filled_region(plane: SketchPlane, loops: list[tuple[bool, list]], tol: float) -> list[Face]:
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
    rect = _occ_planar_face(plane, Wire(_edges([Line(corners[k - 1], corners[k]) for k in range(4)],
                                                 plane)), [])
    edges = [e for _, curves in loops for e in _edges(curves, plane)]
    kept = []
    for piece in _occ_split(rect, edges):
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
    return kept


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


def _extrude(ext: Extrude, name: str | None, strict: bool = False):
    """The solid that one sketch-extrude pair sweeps (before its boolean)."""
    lo, hi = extent_range(ext)
    plane = ext.plane
    if hi - lo <= max(REL_POINT_TOL * float(ext.sketch_size), ABS_POINT_TOL):
        raise _fail("degenerate extrusion", name, f"extent from {lo:.3g} to {hi:.3g}", _NoVolume)
    # The face is made where the sweep starts, so one prism spans both sides of the plane.
    start = SketchPlane(plane.origin + lo * plane.normal, plane.x_axis, plane.y_axis, plane.normal)
    faces = _profile_faces(ext, start, name, strict)
    direction = Vector(*(plane.normal * (hi - lo)))
    try:
        prisms = [Solid.extrude(f, direction) for f in faces]
    except Exception as e:
        raise _fail("extrusion failed", name, f"{type(e).__name__}: {e}") from e
    return prisms[0] if len(prisms) == 1 else Part(prisms)


_FUSE, _CUT, _COMMON = "fuse", "cut", "common"
_BOOLEAN = {M.NEW_BODY: _FUSE, M.JOIN: _FUSE, M.CUT: _CUT, M.INTERSECT: _COMMON}


def _apply(body, kind: str, tools: list, name: str | None):
    """``body`` fused with, cut by, or intersected with ``tools`` (one kernel call)."""
    try:
        out = _occ_boolean(kind, body, tools)
    except InvalidSolidError:
        raise
    except Exception as e:
        raise _fail("boolean failed", name, f"{kind}: {type(e).__name__}: {e}") from e
    if out is None or out.is_null:
        raise _fail("boolean failed", name, f"{kind}: no shape")
    if not out.solids():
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

    The fast way first: consecutive extrusions with the same boolean go to the kernel in one
    call (fusing or cutting several tools at once is the same as one after another), faces
    without holes unchecked. Only if that result is not a valid solid, the careful way: one
    boolean at a time, every face checked and refilled where invalid. Deterministic.

    Raises InvalidSolidError (a classified reason, naming the model) or CADFormatError (a
    vector that does not decode).
    """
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


def _build(seq: CADSequence, name: str | None, skip_degenerate: bool, careful: bool) -> Part:
    try:
        steps: list[tuple[str, object]] = []
        skipped: list[InvalidSolidError] = []
        for ext in seq.extrudes:
            kind = _BOOLEAN.get(int(ext.operation))
            if kind is None:
                raise _fail("boolean failed", name, f"unknown operation {ext.operation}")
            try:
                steps.append((kind, _extrude(ext, name, strict=careful)))
            except _NoVolume as e:
                if not skip_degenerate or (kind == _COMMON and steps):
                    raise
                skipped.append(e)
        if not steps:
            raise skipped[0]
        body = steps[0][1]                 # the first extrusion starts the body
        k = 1
        while k < len(steps):
            kind = steps[k][0]
            j = k + 1
            if kind != _COMMON and not careful:    # (a common of several tools is their union's)
                while j < len(steps) and steps[j][0] == kind:
                    j += 1
            body = _apply(body, kind, [t for _, t in steps[k:j]], name)
            k = j
        part = body if isinstance(body, Part) else Part([body])
    except CADError:
        raise
    except Exception as e:           # whatever else the kernel raises: still one model's error
        raise _fail("kernel error", name, f"{type(e).__name__}: {e}") from e
    part.skipped_extrusions = len(skipped)
    return check_solid(part, name)


def check_solid(part, name: str | None = None):
    """``part`` itself if it is a valid solid of positive volume, else InvalidSolidError.

    Valid: at least one solid, BRepCheck_Analyzer finds no defect, and the volume is positive
    (above ``REL_VOLUME_TOL`` of its bounding box's).
    """
    if part is None or part.is_null or not part.solids():
        raise _fail("empty result", name, "no solid")
    try:
        valid = _occ_is_valid(part)
    except Exception as e:
        raise _fail("BRepCheck invalid", name, f"analyzer raised {type(e).__name__}") from e
    if not valid:
        raise _fail("BRepCheck invalid", name)
    volume = float(part.volume)
    box = part.bounding_box(optimal=False)
    box_volume = max(box.size.X * box.size.Y * box.size.Z, 0.0)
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
    :func:`deepcad_lit.cad.points.mesh_tolerance` (the one the point sampler uses).
    """
    from .points import mesh_tolerance
    tol = mesh_tolerance(solid) if tolerance is None else tolerance
    return _atomic_write(path, lambda tmp: _b3d_export_stl(solid, tmp, tolerance=tol,
                                                           angular_tolerance=angular_tolerance))


# --- raw OpenCascade, where build123d has no call ----------------------------------------

def _occ_planar_face(plane: SketchPlane, outer: Wire, holes: list[Wire]) -> Face:
    """The face on ``plane`` bounded by ``outer`` with ``holes`` (wires already oriented).

    build123d's ``Face(outer, holes)`` re-derives the plane and runs ShapeFix on every wire
    and face, which is slow and for some hole layouts returns no face at all; here the plane is
    known and the wires are oriented, so the face is made directly.
    """
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.gp import gp_Ax3, gp_Dir, gp_Pln, gp_Pnt

    pln = gp_Pln(gp_Ax3(gp_Pnt(*plane.origin), gp_Dir(*plane.normal), gp_Dir(*plane.x_axis)))
    maker = BRepBuilderAPI_MakeFace(pln, outer.wrapped, True)
    for h in holes:
        maker.Add(h.wrapped)
    if not maker.IsDone():
        raise ValueError(f"BRepBuilderAPI_MakeFace error {maker.Error()}")
    return Face(maker.Face())


def _occ_split(face: Face, edges: list[Edge]) -> list[Face]:
    """The pieces of ``face`` cut by ``edges`` (all in its plane)."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Splitter
    from OCP.collections import List_TopoDS_Shape
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    args, tools = List_TopoDS_Shape(), List_TopoDS_Shape()
    args.Append(face.wrapped)
    for e in edges:
        tools.Append(e.wrapped)
    splitter = BRepAlgoAPI_Splitter()
    splitter.SetArguments(args)
    splitter.SetTools(tools)
    splitter.SetRunParallel(False)
    splitter.Build()
    if not splitter.IsDone():
        raise ValueError("BRepAlgoAPI_Splitter failed")
    pieces, explorer = [], TopExp_Explorer(splitter.Shape(), TopAbs_FACE)
    while explorer.More():
        pieces.append(Face(TopoDS.Face(explorer.Current())))
        explorer.Next()
    return pieces


def _occ_boolean(kind: str, body, tools: list):
    """``body`` fused with / cut by / intersected with ``tools``: one kernel call on this
    thread, without the history records build123d keeps, same-domain faces unified after."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse
    from OCP.collections import List_TopoDS_Shape
    from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain

    op = {_FUSE: BRepAlgoAPI_Fuse, _CUT: BRepAlgoAPI_Cut, _COMMON: BRepAlgoAPI_Common}[kind]()
    args, tls = List_TopoDS_Shape(), List_TopoDS_Shape()
    args.Append(body.wrapped)
    for t in tools:
        tls.Append(t.wrapped)
    op.SetArguments(args)
    op.SetTools(tls)
    op.SetRunParallel(False)
    op.SetToFillHistory(False)
    op.Build()
    if not op.IsDone():
        raise ValueError(f"{kind} not done")
    shape = op.Shape()
    # As build123d's operators do: merge the faces and edges a boolean leaves split on one
    # surface (fewer faces for the next boolean and the mesh; one fewer invalid model of the
    # faithful vectors of cad_json/0001 than without).
    unify = ShapeUpgrade_UnifySameDomain(shape, True, True, True)
    unify.AllowInternalEdges(False)
    unify.Build()
    shape = unify.Shape()
    from OCP.TopAbs import TopAbs_COMPOUND, TopAbs_SOLID
    from OCP.TopoDS import TopoDS
    if shape.ShapeType() == TopAbs_COMPOUND:
        return Part(TopoDS.Compound(shape))
    if shape.ShapeType() == TopAbs_SOLID:
        return Part([Solid(TopoDS.Solid(shape))])
    raise ValueError(f"{kind} gave a shape of type {shape.ShapeType()}")


def _occ_reversed(wire: Wire) -> Wire:
    from OCP.TopoDS import TopoDS
    return Wire(TopoDS.Wire(wire.wrapped.Reversed()))


def _occ_is_valid(shape) -> bool:
    """BRepCheck_Analyzer on this thread (build123d's ``is_valid`` asks for a thread pool)."""
    from OCP.BRepCheck import BRepCheck_Analyzer
    return bool(BRepCheck_Analyzer(shape.wrapped).IsValid())


def _occ_triangulation(shape, tolerance: float, angular_tolerance: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 triangles of ``shape`` meshed afresh.

    build123d's ``tessellate`` keeps any finer mesh already on the shape (so the result
    depends on what was done to it before), meshes with relative deflection and threads, and
    builds a Python Vector per node; here any old mesh is removed first, the deflection is
    absolute, one thread, and the nodes go straight into arrays.
    """
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.BRepTools import BRepTools
    from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    wrapped = shape.wrapped
    BRepTools.Clean_s(wrapped)
    BRepMesh_IncrementalMesh(wrapped, float(tolerance), False, float(angular_tolerance), False)
    verts, tris, offset = [], [], 0
    explorer = TopExp_Explorer(wrapped, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        explorer.Next()
        loc = TopLoc_Location()
        poly = BRep_Tool.Triangulation_s(face, loc)
        if poly is None:
            continue
        n = poly.NbNodes()
        nodes = [poly.Node(i) for i in range(1, n + 1)]
        v = np.array([(p.X(), p.Y(), p.Z()) for p in nodes], dtype=np.float64).reshape(-1, 3)
        if not loc.IsIdentity():
            t = loc.Transformation()
            m = np.array([[t.Value(r, c) for c in range(1, 5)] for r in range(1, 4)])
            v = v @ m[:, :3].T + m[:, 3]
        f = np.array([poly.Triangle(i).Get() for i in range(1, poly.NbTriangles() + 1)],
                     dtype=np.int64).reshape(-1, 3) - 1 + offset
        if face.Orientation() == TopAbs_REVERSED:
            f = f[:, ::-1]
        verts.append(v)
        tris.append(f)
        offset += n
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(verts), np.concatenate(tris)
