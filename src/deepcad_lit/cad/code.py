"""A model as editable CAD code: a standalone build123d script that rebuilds its solid.

:func:`model_code` takes a :class:`~deepcad_lit.cad.sequence.CADSequence`, an (N, 17) vector
or the path of a DeepCAD JSON / ``.h5`` vector file and returns the text of a Python script:

- a docstring naming the model, its units and its frame;
- the model's parameters, named at the top (``extrude_2_depth = 0.25``,
  ``sketch_1_circle_1_radius = 0.125``): change one line and run it again;
- a header of small construction helpers, the same in every script;
- per extrusion: its sketch plane (origin and axes as numbers, in the world frame), each loop
  curve by curve (``line``, ``arc`` through its mid point, ``circle``: one statement each, (x,
  y) in the plane), its extent (one-sided, symmetric, two-sided) and its boolean (new body,
  join, cut, intersect);
- ``part``, the solid (a build123d ``Part``), and, run as a program, ``NAME.step`` and
  ``NAME.stl`` written beside the script (or into the folder given as its one argument).

Exactness: the script makes the same OpenCascade calls, in the same order and on the same
numbers, as :func:`deepcad_lit.cad.solid.build_solid` did for that model -- the generator
writes down the :class:`~deepcad_lit.cad.solid.Construction` that build_solid recorded (its
cleaned loops, the slab-sharing extrusions united as faces, the booleans it merged into one
kernel call, the careful rebuild where the fast one was not valid, a region filled piece by
piece where its loops make no valid face: ``filled``, a helper only such scripts carry).
Numbers are written with ``repr`` (they read back as the same doubles). The solid's volume,
face count and bounding box therefore agree with build_solid's (the tests and
``benchmarks/to_code.py`` check it on real data). One case is the same loop written another
way, named in the script: a loop that build_solid ran clockwise (the script runs every loop
counter-clockwise and every hole the other way), written reversed.

Units and frame (what a script's numbers mean): a DeepCAD JSON is written in its own units
(Onshape's, the model's world frame); a vector in the DeepCAD normalised frame (the model
scaled about the world origin by 0.75 / its largest bounding-box coordinate, not centred, so
it lies in [-0.75, 0.75]^3; then quantised to 256 levels, which decoding turns back into
these numbers), or times ``scale``. No torch here.
"""

from __future__ import annotations

import math
import os
import textwrap
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import macro as M
from .curves import Arc, Circle, Line
from .errors import CADFormatError
from .sequence import CADSequence

#: The flavours a script can be written in.
FLAVOURS: tuple[str, ...] = ("build123d",)

UNITS_MODEL = "model"            # a JSON's own units
UNITS_NORMALISED = "normalised"  # the DeepCAD vectors' frame

_OPERATION = {M.NEW_BODY: "new body", M.JOIN: "join", M.CUT: "cut", M.INTERSECT: "intersect"}
_EXTENT = {M.ONE_SIDED: "one_sided", M.SYMMETRIC: "symmetric", M.TWO_SIDED: "two_sided"}
_BOOLEAN_CALL = {"fuse": "fuse", "cut": "cut", "common": "intersect"}


def num(x: float) -> str:
    """A float as the script writes it: the shortest text that reads back as the same
    double (``repr``)."""
    return repr(float(x))


def vec(v) -> str:
    return "(" + ", ".join(num(x) for x in v) + ")"


WIDTH = 100     # a script's lines, where a call's arguments can be broken


def wrapped(head: str, args: list[str], tail: str = ")") -> list[str]:
    """``head`` + the arguments joined + ``tail`` on one line, or broken after commas with
    the continuation lines aligned under the first argument."""
    line = head + ", ".join(args) + tail
    if len(line) <= WIDTH or not args:
        return [line]
    lines, cur, pad = [], head, " " * len(head)
    for k, a in enumerate(args):
        piece = a + (", " if k < len(args) - 1 else tail)
        if len(cur) + len(piece.rstrip()) > WIDTH and cur.strip() and cur != head:
            lines.append(cur.rstrip())
            cur = pad
        cur += piece
    lines.append(cur.rstrip())
    return lines


def numbers(ks: list[int]) -> str:
    """``1-13, 15`` of sorted extrusion numbers."""
    out, k = [], 0
    while k < len(ks):
        j = k
        while j + 1 < len(ks) and ks[j + 1] == ks[j] + 1:
            j += 1
        out.append(f"{ks[k]}-{ks[j]}" if j > k + 1 else ", ".join(map(str, ks[k:j + 1])))
        k = j + 1
    return ", ".join(out)


# --- inputs --------------------------------------------------------------------------------

def read_model(source, name: str | None = None, *, scale: float | None = None,
               normalize: bool = False) -> tuple[CADSequence, str]:
    """(the sequence, its units) of a model: a CADSequence, an (N, 17) vector, or a path of a
    DeepCAD JSON (model units; ``normalize``: the normalised frame instead) or of an ``.h5``
    vector file (dataset ``vec`` or ``out_vec``). ``scale`` multiplies every length (a
    vector's or a normalised model's; None: 1). Raises CADFormatError naming the source."""
    units = UNITS_NORMALISED
    if isinstance(source, CADSequence):
        seq = source
        units = UNITS_NORMALISED if seq.normalized else UNITS_MODEL
    elif isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        name = name or path
        if path.endswith(".json"):
            from .fusion360 import load_cad_json
            seq = load_cad_json(path)
            units = UNITS_MODEL
        elif path.endswith(".h5"):
            from .h5io import VECTOR_DATASETS, read_vector_file
            seq = _decode(read_vector_file(path, VECTOR_DATASETS), name)
        else:
            raise CADFormatError("not a .json or .h5 file", path)
    else:
        seq = _decode(np.asarray(source), name)
    if normalize and not seq.normalized:
        seq, units = seq.normalize(), UNITS_NORMALISED
    if scale is not None and float(scale) != 1.0:
        seq = CADSequence([e.scaled(float(scale)) for e in seq.extrudes],
                          None if seq.bbox is None else seq.bbox * float(scale),
                          seq.normalized, seq.name)
        units = f"{units} x {float(scale):g}"
    if name and not seq.name:
        seq = replace(seq, name=name)            # the caller's sequence stays as it was
    return seq, units


def _decode(vec_: np.ndarray, name: str | None) -> CADSequence:
    try:
        return CADSequence.from_vector(vec_, name)
    except CADFormatError:
        raise
    except Exception as e:               # whatever the decoder trips on is a format error
        raise CADFormatError(f"vector does not decode ({type(e).__name__}: {e})", name) from e


# --- the script ----------------------------------------------------------------------------

@dataclass
class Placement:
    """A scale about the world origin, then a translation: how ``task=pc2cad`` puts a decoded
    solid where its scan is (:func:`deepcad_lit.cad.frame.place_solid`)."""

    scale: float
    offset: tuple[float, float, float]


def model_code(source, name: str | None = None, *, stem: str | None = None,
               scale: float | None = None, normalize: bool = False,
               flavour: str = "build123d") -> str:
    """The script of one model (module doc). ``name`` names the model in errors and in the
    script (default: the path's); ``stem``: the name of the files it exports (default: the
    name's stem). Raises CADFormatError (no model) or InvalidSolidError (no solid:
    build_solid's reason) naming it."""
    from .solid import construct

    seq, units = read_model(source, name, scale=scale, normalize=normalize)
    _, record = construct(seq, seq.name)
    label = name or seq.name
    return construction_code(record, units=units, name=stem or _stem(label), source=label,
                             flavour=flavour)


def _stem(name: str | None) -> str:
    if not name:
        return "model"
    return Path(str(name)).stem.replace("/", "_") or "model"


def construction_code(record, *, units: str, name: str = "model", source: str | None = None,
                      placement: Placement | None = None, flavour: str = "build123d") -> str:
    """The script of a :class:`~deepcad_lit.cad.solid.Construction` (what
    :func:`~deepcad_lit.cad.solid.construct` returns beside the solid) of a model in
    ``units``; ``placement``: moved after it is built (task=pc2cad's)."""
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour={flavour!r}: expected one of {', '.join(FLAVOURS)}")
    return _Writer(record, units, name, source, placement).text()


class _Writer:
    def __init__(self, record, units: str, name: str, source: str | None,
                 placement: Placement | None):
        self.record, self.units, self.name = record, units, name
        self.source, self.placement = source, placement
        self.extrudes = record.sequence.extrudes
        self.params: list[tuple[str, str, str]] = []     # (name, value, comment)
        self.body: list[str] = []
        self.notes: list[str] = []
        # extrusions a group unites with the same extents share the first one's
        self.extent_of: dict[int, int] = {}
        self.shared: dict[int, list[int]] = {}
        self.filled = False                   # a profile filled piece by piece: its helper

    # --- parameters -----------------------------------------------------------------------
    def param(self, pname: str, value: float, comment: str = "") -> str:
        self.params.append((pname, num(value), comment))
        return pname

    def extent(self, index: int) -> str:
        """``start_k`` of extrusion ``index``: its statement ``start_k, length_k =
        kind(parameters)`` written (the parameters declared) unless it shares one."""
        k = self.extent_of.get(index, index)
        n = k + 1
        if k != index:
            return f"start_{n}"
        ext = self.extrudes[k]
        who = "extrusion" + ("s " + numbers([i + 1 for i in [k] + self.shared[k]])
                             if self.shared.get(k) else f" {n}")
        if ext.extent_type == M.SYMMETRIC:
            args = [self.param(f"extrude_{n}_depth", ext.extent_one,
                               f"{who}: symmetric, this far on each side of the plane")]
        elif ext.extent_type == M.TWO_SIDED:
            args = [self.param(f"extrude_{n}_depth", ext.extent_one,
                               f"{who}: two-sided, this far along the normal"),
                    self.param(f"extrude_{n}_depth_two", ext.extent_two,
                               "... and this far the other way")]
        else:
            args = [self.param(f"extrude_{n}_depth", ext.extent_one,
                               f"{who}: along the plane's normal (< 0: against it)")]
        self.body.append(f"start_{n}, length_{n} = {_EXTENT[int(ext.extent_type)]}"
                         f"({', '.join(args)})")
        return f"start_{n}"

    # --- loops ----------------------------------------------------------------------------
    def loop(self, var: str, curves: list[tuple], sketch: int, circles: list[int]) -> str:
        """``var = [curve, ...]``, one line per curve (circles' radii as parameters)."""
        items = []
        for c in curves:
            if c[0] == "circle":
                circles[0] += 1
                r = self.param(f"sketch_{sketch}_circle_{circles[0]}_radius", c[2],
                               f"circle {circles[0]} of sketch {sketch}")
                items.append(f"circle({vec(c[1])}, {r})")
            else:
                items.append(f"{c[0]}({', '.join(vec(p) for p in c[1:])})")
        if len(items) == 1:
            self.body.append(f"{var} = [{items[0]}]")
        else:
            self.body += [f"{var} = ["] + [f"    {it}," for it in items] + ["]"]
        return var

    def sweep_face(self, pos: int) -> str:
        """The statements of one sweep's plane, extent, loops and face; returns the face's
        name."""
        s = self.record.sweeps[pos]
        n = s.index + 1
        p = s.plane
        self.body += wrapped(f"plane_{n} = sketch_plane(", [
            f"origin={vec(p.origin)}", f"x_axis={vec(p.x_axis)}", f"y_axis={vec(p.y_axis)}",
            f"normal={vec(p.normal)}"])
        start = self.extent(s.index)
        circles = [0]
        if s.filled is not None:
            return self.filled_faces(s, n, start, circles)
        names, h = [], 0
        for lp in [lp for lp in s.loops if lp.outer] + [lp for lp in s.loops if not lp.outer]:
            curves = curve_tuples(lp.curves)
            # face() runs the outer loop as written and every hole the other way: a loop that
            # build_solid ran otherwise is written reversed (the same loop)
            if lp.reversed == lp.outer:
                curves = reversed_loop(curves)
                self.notes.append(f"sketch {n} has a loop written the other way round from "
                                  "its data (build_solid ran its wire so)")
            if lp.outer:
                var = f"outer_{n}"
            else:
                h += 1
                var = f"hole_{n}_{h}"
            names.append(self.loop(var, curves, n, circles))
        if s.dropped_loops:
            self.body.append(f"# ({s.dropped_loops} more loop(s) of no area left out, as "
                             "build_solid leaves them)")
        self.body += wrapped(f"face_{n} = face(", [f"plane_{n}", start, *names])
        return f"face_{n}"

    def filled_faces(self, s, n: int, start: str, circles: list[int]) -> str:
        """A profile whose loops make no valid face (holes that touch or cross the outer
        loop, a boundary that crosses itself): its loops as they are, in the profile's order,
        and ``filled``, build_solid's way of making the region they enclose."""
        self.filled = True
        self.notes.append(f"sketch {n}: its loops make no valid face, so the region they "
                          "enclose is filled piece by piece (filled), as build_solid does")
        names, h, outer = [], 0, 0
        for k, lp in enumerate(s.loops):
            if lp.outer:
                var, outer = f"outer_{n}", k
            else:
                h += 1
                var = f"hole_{n}_{h}"
            names.append(self.loop(var, curve_tuples(lp.curves), n, circles))
        self.body += wrapped(f"face_{n} = filled(", [f"plane_{n}", start,
                                                     "[" + ", ".join(names) + "]",
                                                     f"outer={outer}", f"tol={num(s.tol)}"])
        return f"face_{n}"

    # --- the whole ------------------------------------------------------------------------
    def share_extents(self) -> None:
        for _, groups in self.record.steps:
            for members in groups:
                first = self.record.sweeps[members[0]].index
                a = self.extrudes[first]
                for pos in members[1:]:
                    i = self.record.sweeps[pos].index
                    b = self.extrudes[i]
                    if (int(a.extent_type), float(a.extent_one), float(a.extent_two)) == (
                            int(b.extent_type), float(b.extent_one), float(b.extent_two)):
                        self.extent_of[i] = first
                        self.shared.setdefault(first, []).append(i)

    def skipped_before(self, index: int, done: set[int]) -> None:
        for i in sorted(set(self.record.skipped) - done):
            if i < index:
                e = self.extrudes[i]
                self.body += ["", f"# --- extrusion {i + 1} ({_OPERATION[int(e.operation)]}) "
                              "sweeps no volume: left out, as build_solid leaves it ---"]
                done.add(i)

    def text(self) -> str:
        rec = self.record
        self.share_extents()
        done: set[int] = set()
        for step_no, (kind, groups) in enumerate(rec.steps):
            solids = []
            for members in groups:
                faces = []
                for pos in members:
                    s = rec.sweeps[pos]
                    self.skipped_before(s.index, done)
                    e = self.extrudes[s.index]
                    self.body += ["", f"# --- extrusion {s.index + 1}: "
                                  f"{_OPERATION[int(e.operation)]}, "
                                  f"{_EXTENT[int(e.extent_type)].replace('_', '-')} ---"]
                    faces.append(self.sweep_face(pos))
                first = rec.sweeps[members[0]].index + 1
                if len(members) > 1:
                    together = numbers([rec.sweeps[p].index + 1 for p in members])
                    self.body.append(f"# extrusions {together} sweep the same slab: their "
                                     "faces are united and extruded once")
                    self.body += wrapped(f"faces_{first} = unite(", faces)
                    faces = [f"faces_{first}"]
                self.body.append(f"solid_{first} = extrude({faces[0]}, plane_{first}, "
                                 f"length_{first})")
                solids.append(f"solid_{first}")
            self.boolean(step_no, kind, solids)
        self.skipped_before(len(self.extrudes), done)
        self.body += ["", "part = as_part(body)"]
        if self.placement is not None:
            pl = self.placement
            self.body += ["# placed on the scan it was made from: scaled about the origin, "
                          "then moved",
                          f"part = part.scale({num(pl.scale)}).translate({vec(pl.offset)})"]
        return self.assemble()

    def boolean(self, step_no: int, kind: str, solids: list[str]) -> None:
        rec = self.record
        if step_no == 0:
            if rec.careful:          # one sweep: its prisms together (a region filled as pieces)
                filled = rec.sweeps[0].filled
                self.body.append(f"body = {solids[0]}[0]" if filled is None or len(filled) == 1
                                 else f"body = compound({solids[0]})")
            elif len(rec.steps[0][1]) == 1 and len(rec.steps[0][1][0]) == 1:
                self.body.append(f"body = {solids[0]}[0]")        # one face: one prism
            else:
                self.body += wrapped("body = fuse(", solids)
            return
        clean = ["clean=True"] if rec.careful else []
        self.body += wrapped(f"body = {_BOOLEAN_CALL[kind]}(", ["body", *solids, *clean])

    def assemble(self) -> str:
        rec = self.record
        n_ext = len(self.extrudes)
        what = (f"{n_ext} extrusion{'s' if n_ext != 1 else ''}"
                + (f" ({len(rec.skipped)} of no volume left out)" if rec.skipped else ""))
        base, _, times = self.units.partition(" x ")
        units = UNITS_TEXT.get(base, base) + (f", times {times}" if times else "")
        paragraphs = [
            [f"Units: {units}.",
             "Frame: the model's world frame. A sketch plane is its origin and unit axes in "
             "that frame; a curve is (x, y) in its plane; the outer loop comes first, every "
             "loop runs counter-clockwise about the normal (a hole is cut the other way)."
             + (" Placed: scaled and moved onto the scan it was made from (the last lines)."
                if self.placement else "")],
            [f"Run: python {self.name}.py [OUT_DIR] writes {self.name}.step and "
             f"{self.name}.stl (beside this file by default).",
             "Import: `part` is the solid (a build123d Part)."],
            ["Written by deepcad_lit.cad.code" + (f" from {self.source}" if self.source else "")
             + ": the kernel calls of deepcad_lit's build_solid "
             + ("(its careful way: one boolean at a time, each result cleaned)"
                if rec.careful else "(its fast way: booleans merged, results not cleaned)")
             + ", so the same solid.",
             *[f"Note: {note}." for note in dict.fromkeys(self.notes)]]]
        doc = [f'"""{self.name} as build123d code: {what}.']
        for para in paragraphs:
            doc.append("")
            for text in para:
                doc += textwrap.wrap(text, WIDTH, break_long_words=False,
                                     break_on_hyphens=False)
        doc.append('"""')
        width = max((len(p) + len(v) + 3 for p, v, _ in self.params), default=0)
        params = ["", "# --- parameters: change one, run again " + "-" * 54]
        for p, v, c in self.params:
            stmt = f"{p} = {v}"
            params.append(f"{stmt:<{width}}  # {c}" if c else stmt)
        tail = ["", "", 'if __name__ == "__main__":',
                "    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent",
                "    out.mkdir(parents=True, exist_ok=True)",
                f"    export_step(part, str(out / \"{self.name}.step\"))",
                f"    export_stl(part, str(out / \"{self.name}.stl\"), "
                "tolerance=1e-3 * part.bounding_box().diagonal)"]
        helpers = HEADER_HELPERS.rstrip() + (HEADER_FILLED.rstrip() if self.filled else "")
        imports = HEADER_IMPORTS + ("\nimport math\n\nfrom build123d import Face\n"
                                    "from OCP.BRepAlgoAPI import BRepAlgoAPI_Splitter"
                                    if self.filled else "")
        return "\n".join(doc + [imports] + params + ["", helpers] + self.body + tail) + "\n"


UNITS_TEXT = {
    UNITS_MODEL: "the model's own, as its JSON gives them (a DeepCAD JSON: Onshape's metres)",
    UNITS_NORMALISED: "DeepCAD's normalised frame (the model scaled about the world origin by "
                      "0.75 / its largest bounding-box coordinate, not centred; a vector's "
                      "levels decoded)",
}


def curve_tuples(curves: list) -> list[tuple]:
    """A cleaned loop of :mod:`~deepcad_lit.cad.curves` objects as the script writes it:
    ``("line", start, end)``, ``("arc", start, mid, end)``, ``("circle", center, radius)``.
    ValueError unless each curve starts at the very point the one before it ends (the
    script's wire joins them there, as build_solid's did)."""
    out = []
    for c in curves:
        if isinstance(c, Circle):
            out.append(("circle", c.center, float(c.radius)))
        elif isinstance(c, Line):
            out.append(("line", c.start, c.end))
        elif isinstance(c, Arc):
            out.append(("arc", c.start, c.mid, c.end))
        else:
            raise ValueError(f"unknown curve {type(c).__name__}")
    if len(out) > 1:
        ends = [id(c.end) for c in curves]
        if len(set(ends)) != len(ends) or any(
                curves[k].start is not curves[k - 1].end for k in range(len(curves))):
            raise ValueError("a loop whose curves do not share their end points")
    return out


def reversed_loop(curves: list[tuple]) -> list[tuple]:
    """The same loop run the other way round, from the same first point."""
    if curves[0][0] == "circle":
        return list(curves)
    return [(c[0], *c[:0:-1]) for c in reversed(curves)]


# --- the header every script carries -------------------------------------------------------

HEADER_IMPORTS = '''
import sys
from pathlib import Path

from build123d import Part, export_step, export_stl
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse
from OCP.BRepBuilderAPI import (BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace,
                                BRepBuilderAPI_MakeVertex, BRepBuilderAPI_MakeWire)
from OCP.BRepLib import BRepLib
from OCP.BRepPrimAPI import BRepPrimAPI_MakePrism
from OCP.GC import GC_MakeArcOfCircle
from OCP.Geom import Geom_Plane
from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
from OCP.TopAbs import TopAbs_COMPOUND, TopAbs_EDGE, TopAbs_FACE
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Compound
from OCP.collections import List_TopoDS_Shape
from OCP.gp import gp_Ax2, gp_Ax3, gp_Circ, gp_Dir, gp_Pln, gp_Pnt, gp_Vec'''

HEADER_HELPERS = '''
# --- construction: the same in every script (deepcad_lit's build_solid, call for call) ------
def line(start, end):
    return ("line", start, end)


def arc(start, mid, end):
    return ("arc", start, mid, end)


def circle(center, radius):
    return ("circle", center, radius)


def sketch_plane(origin, x_axis, y_axis, normal):
    return (origin, x_axis, y_axis, normal)


def one_sided(depth):
    """(start, length) along the normal of an extrusion by ``depth`` (< 0: against it)."""
    lo, hi = (0.0, depth) if depth >= 0 else (depth, 0.0)
    return lo, hi - lo


def symmetric(depth):
    lo, hi = -abs(depth), abs(depth)
    return lo, hi - lo


def two_sided(depth, depth_two):
    lo, hi = (-depth_two, depth) if depth >= 0 else (depth, depth_two)
    return lo, hi - lo


def _point(plane, start, p):
    """The world point of ``p`` (x, y) on ``plane`` moved ``start`` along its normal."""
    (o, x, y, n), (u, v) = plane, p
    return gp_Pnt(*[o[i] + start * n[i] + u * x[i] + v * y[i] for i in range(3)])


def _edges(plane, start, loop):
    """The loop's edges on ``plane`` moved ``start``; each curve ends at the next one's start
    and shares its vertex."""
    if loop[0][0] == "circle":
        axes = gp_Ax2(_point(plane, start, loop[0][1]), gp_Dir(*plane[3]), gp_Dir(*plane[1]))
        return [BRepBuilderAPI_MakeEdge(gp_Circ(axes, float(loop[0][2]))).Edge()]
    points = [_point(plane, start, c[1]) for c in loop]
    vertices = [BRepBuilderAPI_MakeVertex(p).Vertex() for p in points]
    edges = []
    for k, c in enumerate(loop):
        if tuple(c[-1]) != tuple(loop[(k + 1) % len(loop)][1]):
            raise ValueError(f"curve {k + 1} of a loop ends where the next does not start")
        a, b = vertices[k], vertices[(k + 1) % len(loop)]
        if c[0] == "line":
            edges.append(BRepBuilderAPI_MakeEdge(a, b).Edge())
        else:
            mid, end = _point(plane, start, c[2]), points[(k + 1) % len(loop)]
            arc3 = GC_MakeArcOfCircle(points[k], mid, end).Value()
            edges.append(BRepBuilderAPI_MakeEdge(arc3, a, b).Edge())
    return edges


def _wire(plane, start, loop):
    maker = BRepBuilderAPI_MakeWire()
    for k, edge in enumerate(_edges(plane, start, loop)):
        maker.Add(edge)
        if not maker.IsDone():
            raise ValueError(f"curve {k + 1} of a loop does not join the one before it")
    return maker.Wire()


def _plane_face(plane, start, outer, holes=()):
    o, x, _, n = plane
    origin = gp_Pnt(*[o[i] + start * n[i] for i in range(3)])
    maker = BRepBuilderAPI_MakeFace(gp_Pln(gp_Ax3(origin, gp_Dir(*n), gp_Dir(*x))), outer, False)
    for hole in holes:
        maker.Add(hole)
    return maker.Face()


def face(plane, start, outer, *holes):
    """[the face bounded by ``outer`` minus ``holes``] on ``plane`` moved ``start``."""
    holes = [TopoDS.Wire(_wire(plane, start, h).Reversed()) for h in holes]
    return [_plane_face(plane, start, _wire(plane, start, outer), holes)]


def _shapes(shape, kind):
    out, explorer = [], TopExp_Explorer(shape, kind)
    while explorer.More():
        out.append(explorer.Current())
        explorer.Next()
    return out


def _with_pcurves(shape):
    """Each edge's 2D curve on each planar face stored once (build_solid does, for speed)."""
    for f in map(TopoDS.Face, _shapes(shape, TopAbs_FACE)):
        if isinstance(BRep_Tool.Surface_s(f), Geom_Plane):
            for e in _shapes(f, TopAbs_EDGE):
                BRepLib.BuildPCurveForEdgeOnPlane_s(TopoDS.Edge(e), f)
    return shape


def extrude(faces, plane, length):
    """[a prism of each face], swept ``length`` along the plane's normal."""
    along = gp_Vec(*[n * length for n in plane[3]])
    return [_with_pcurves(BRepPrimAPI_MakePrism(f, along).Shape()) for f in faces]


def clean(shape):
    """Faces and edges split on one surface merged (build123d's ``clean``)."""
    unify = ShapeUpgrade_UnifySameDomain(shape, True, True, True)
    unify.AllowInternalEdges(False)
    unify.Build()
    return unify.Shape()


def _boolean(op, shapes, unify=False):
    """One kernel call: the first shape with the others as tools."""
    if len(shapes) == 1:
        return shapes[0]
    args, tools = List_TopoDS_Shape(), List_TopoDS_Shape()
    args.Append(shapes[0])
    for s in shapes[1:]:
        tools.Append(s)
    op.SetArguments(args)
    op.SetTools(tools)
    op.SetRunParallel(False)
    op.SetToFillHistory(False)
    op.SetCheckInverted(False)
    op.Build()
    if not op.IsDone():
        raise ValueError(f"{type(op).__name__} failed")
    return clean(op.Shape()) if unify else op.Shape()


def _flat(items):
    return [s for item in items for s in (item if isinstance(item, list) else [item])]


def unite(*faces):
    """Coplanar faces as one region: fused in their plane, then cleaned."""
    faces = _flat(faces)
    if len(faces) == 1:
        return faces
    return _shapes(clean(_boolean(BRepAlgoAPI_Fuse(), faces)), TopAbs_FACE)


def fuse(*shapes, clean=False):
    return _boolean(BRepAlgoAPI_Fuse(), _flat(shapes), clean)


def cut(*shapes, clean=False):
    return _boolean(BRepAlgoAPI_Cut(), _flat(shapes), clean)


def intersect(*shapes, clean=False):
    return _boolean(BRepAlgoAPI_Common(), _flat(shapes), clean)


def compound(shapes):
    out, builder = TopoDS_Compound(), BRep_Builder()
    builder.MakeCompound(out)
    for s in shapes:
        builder.Add(out, s)
    return out


def as_part(shape):
    if shape.ShapeType() == TopAbs_COMPOUND:
        return Part(TopoDS.Compound(shape))
    return Part(compound([shape]))
'''

HEADER_FILLED = '''


# --- a region whose loops make no valid face: filled piece by piece (build_solid's way) ---
def _arc_centre(s, m, e):
    d = 2 * (s[0] * (m[1] - e[1]) + m[0] * (e[1] - s[1]) + e[0] * (s[1] - m[1]))
    q = [p[0] ** 2 + p[1] ** 2 for p in (s, m, e)]
    return ((q[0] * (m[1] - e[1]) + q[1] * (e[1] - s[1]) + q[2] * (s[1] - m[1])) / d,
            (q[0] * (e[0] - m[0]) + q[1] * (s[0] - e[0]) + q[2] * (m[0] - s[0])) / d)


def _polyline(loop, n_arc=48):
    """Points along a loop (arcs and circles sampled), for winding numbers."""
    if loop[0][0] == "circle":
        (cx, cy), r = loop[0][1], loop[0][2]
        return [(cx + r * math.cos(2 * math.pi * k / (4 * n_arc)),
                 cy + r * math.sin(2 * math.pi * k / (4 * n_arc))) for k in range(4 * n_arc)]
    pts = []
    for c in loop:
        pts.append(c[1])
        if c[0] == "arc":
            s, m, e = c[1:]
            cx, cy = _arc_centre(s, m, e)
            r = math.hypot(s[0] - cx, s[1] - cy)
            a0, a1 = math.atan2(s[1] - cy, s[0] - cx), math.atan2(e[1] - cy, e[0] - cx)
            ccw = (m[0] - s[0]) * (e[1] - m[1]) - (m[1] - s[1]) * (e[0] - m[0]) > 0
            sweep = (a1 - a0) % (2 * math.pi) if ccw else -((a0 - a1) % (2 * math.pi))
            pts += [(cx + r * math.cos(a0 + sweep * k / n_arc),
                     cy + r * math.sin(a0 + sweep * k / n_arc)) for k in range(1, n_arc)]
    return pts


def _winding(p, poly):
    n = 0
    for k in range(len(poly)):
        (ax, ay), (bx, by) = poly[k], poly[(k + 1) % len(poly)]
        ax, ay, bx, by = ax - p[0], ay - p[1], bx - p[0], by - p[1]
        side = ax * by - bx * ay
        n += (ay <= 0 < by and side > 0) - (ay > 0 >= by and side < 0)
    return n


def filled(plane, start, loops, outer, tol):
    """[the faces of the region ``loops`` enclose] where their own face is not valid: a
    rectangle on the plane split by every edge, a piece kept where the outer loop winds
    about it and no hole does, the pieces kept fused and cleaned."""
    polys = [(k == outer, _polyline(loop)) for k, loop in enumerate(loops)]
    pts = [p for _, poly in polys for p in poly]
    lo = [min(p[i] for p in pts) for i in (0, 1)]
    hi = [max(p[i] for p in pts) for i in (0, 1)]
    margin = 0.05 * max(hi[0] - lo[0], hi[1] - lo[1]) + 10 * tol
    lo, hi = [v - margin for v in lo], [v + margin for v in hi]
    c = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    rect = _plane_face(plane, start, _wire(plane, start, [line(c[k - 1], c[k]) for k in range(4)]))
    splitter, args, tools = BRepAlgoAPI_Splitter(), List_TopoDS_Shape(), List_TopoDS_Shape()
    args.Append(rect)
    for loop in loops:
        for e in _edges(plane, start, loop):
            tools.Append(e)
    splitter.SetArguments(args)
    splitter.SetTools(tools)
    splitter.SetRunParallel(False)
    splitter.Build()
    o, x, y, n = plane
    origin = [o[i] + start * n[i] for i in range(3)]
    kept = []
    for piece in map(Face, map(TopoDS.Face, _shapes(splitter.Shape(), TopAbs_FACE))):
        try:      # a point inside the piece: the centre of its largest triangle
            verts, tris = piece.tessellate(0.1 * piece.bounding_box(optimal=False).diagonal, 0.5)
        except Exception:
            continue
        if not tris:
            continue
        uv = []
        for v in verts:
            d = (v.X - origin[0], v.Y - origin[1], v.Z - origin[2])
            uv.append((sum(d[i] * x[i] for i in range(3)), sum(d[i] * y[i] for i in range(3))))

        def area(t):
            a, b, d = (uv[i] for i in t)
            return abs((b[0] - a[0]) * (d[1] - a[1]) - (b[1] - a[1]) * (d[0] - a[0]))

        t = max(tris, key=area)
        p = tuple(sum(uv[i][j] for i in t) / 3 for j in (0, 1))
        if any(_winding(p, q) != 0 for is_outer, q in polys if is_outer) and all(
                _winding(p, q) == 0 for is_outer, q in polys if not is_outer):
            kept.append(piece)
    if len(kept) > 1:
        kept = list(kept[0].fuse(*kept[1:]).clean().faces())
    if not kept:
        raise ValueError("the holes cover the whole region")
    return [f.wrapped for f in kept]
'''


__all__ = ["model_code", "construction_code", "read_model", "Placement", "FLAVOURS",
           "UNITS_MODEL", "UNITS_NORMALISED"]


# --- in the fault-isolated workers ----------------------------------------------------------

def write_script_job(payload: dict, n_points: int = 0, seed: int = 0) -> np.ndarray:
    """A :data:`deepcad_lit.cad.workers.CloudJob`: the script of ``payload["source"]`` (a
    path or a vector) written to ``payload["out"]`` (atomically). Options: ``name`` (the
    model's, in errors and the script), ``scale``, ``normalize``, ``protocol`` (None: a
    vector's rows as they are; ``release`` / ``strict``: read as a generated vector,
    :func:`deepcad_lit.cad.sequence.generated_rows`), ``flavour``. Returns no points (0, 3).
    Raises CADFormatError / InvalidSolidError naming the model."""
    from .atomic import write_text

    del n_points, seed
    source, name = payload["source"], payload.get("name")
    protocol = payload.get("protocol")
    if protocol is not None and not (isinstance(source, (str, os.PathLike))
                                     and os.fspath(source).endswith(".json")):
        from .h5io import VECTOR_DATASETS, read_vector_file
        from .sequence import generated_rows
        if isinstance(source, (str, os.PathLike)):
            source = read_vector_file(source, VECTOR_DATASETS)
        source = generated_rows(np.asarray(source), protocol, name)
    text = model_code(source, name, stem=payload.get("stem"), scale=payload.get("scale"),
                      normalize=bool(payload.get("normalize")),
                      flavour=payload.get("flavour") or "build123d")
    write_text(payload["out"], text)
    return np.zeros((0, 3), np.float32)
