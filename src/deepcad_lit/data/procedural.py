"""The built-in procedural dataset: seeded sketch-extrude models in the DeepCAD JSON schema.

A user who has downloaded nothing still gets data to train and test on. Each model is a
small mechanical part made the way a designer makes one in Onshape: a base sketch (plates,
discs, rounded rectangles, slots, polygons, L/T/U sections, arches, D-shapes, sectors, with
holes as inner loops) extruded one-sided, symmetric or two-sided, then bosses stacked on its
faces, pockets, through holes and hole patterns cut into them, cross holes and ribs through
them, flanges in their own plane, now and then an intersection; sketch planes are Onshape's
six standard planes and planes on the faces of earlier features (so on and off the world
axes), occasionally a rotated or fully oblique frame. Dimensions are in metres on a grid of
round values, like the real data.

The distributions (extrusions per model, loops per profile, the Line/Arc/Circle mix, plane
orientations, extent types, sizes) are shaped after the real data of ``cad_json/0001`` as
measured with the project's converter (``benchmarks/procedural.py`` prints both side by
side; see :data:`N_EXTRUDE_PROBS`).

Every model is checked before it is kept: it parses with :func:`deepcad_lit.cad.parse_json`,
converts with ``to_vector`` within the limits of :mod:`deepcad_lit.cad.macro`, and
:func:`deepcad_lit.cad.solid.build_solid` makes a valid solid of it, whose exact bounding box
becomes ``properties.bounding_box`` (the oracle that Onshape writes in the real files). A model
that fails is drawn again from the same generator (so a seed still fixes the result).

API:

- :func:`generate_model` ``(rng) -> dict``: one checked JSON document.
- :func:`sample_model` ``(rng) -> dict``: one unchecked draw (analytic box), and
  :func:`finalize_model` ``(doc) -> CADSequence``, which checks a draw and writes its box; the
  share of draws that pass is the generator's raw validity rate.
- :func:`generate_dataset` ``(out, n, seed=0, workers=None)``: ``out/cad_json/XXXX/ID.json``,
  ``out/cad_vec/XXXX/ID.h5`` (release encoding), ``out/train_val_test_split.json`` (90/5/5),
  parallel, atomic, resumable, the same files for a seed whatever the number of workers.
- :func:`vector_statistics`, :func:`reference_statistics`, :func:`format_comparison`: the
  statistics that the task and the benchmark print beside the real data's.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.curves import Arc, Circle, Line
from deepcad_lit.cad.errors import CADError, CADFormatError, InvalidSolidError
from deepcad_lit.cad.atomic import write_text
from deepcad_lit.cad.h5io import read_vec, write_vec
from deepcad_lit.cad.json_io import load_json, parse_json
from deepcad_lit.cad.sequence import CADSequence
from deepcad_lit.cad.solid import build_solid, extent_range

# Bump when the same seed starts giving different models: a dataset folder records it, and
# resuming a folder made by another version is refused rather than mixing the two.
GENERATOR_VERSION = 1

# --- target distributions (measured on cad_json/0001 with the project's converter) ------
# Sketch-extrude pairs per model (an extrusion of n profiles counts n), real data:
# 1: 61.0%, 2: 15.8, 3: 10.2, 4: 4.7, 5: 4.3, 6: 1.4, 7: 1.4, 8: 0.6, 9: 0.4, 10: 0.1.
# The targets drawn here sit a little above: a draw may stop short of its target when no
# feature fits the 60-row budget or the part offers no free face.
N_EXTRUDE_PROBS = {1: 0.61, 2: 0.15, 3: 0.095, 4: 0.05, 5: 0.045, 6: 0.017, 7: 0.017,
                   8: 0.008, 9: 0.005, 10: 0.003}
# Overall size: log10 of the part's largest half-extent in metres (real boxes: 5% 0.012,
# median 0.053, 95% 1.0 for max |corner|).
LOG10_SIZE_MEAN, LOG10_SIZE_STD, LOG10_SIZE_RANGE = -1.3, 0.5, (-2.0, 0.2)
# Base sketch plane: Onshape's Top, Front, Right and their opposites (real pairs: 54%, 29%,
# 10%, 4%, 2%, 1%); a few frames turned in their plane or fully oblique.
STANDARD_FRAMES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    # name: (x_axis, y_axis); z = x cross y
    "top": ((1, 0, 0), (0, 1, 0)),
    "front": ((1, 0, 0), (0, 0, 1)),
    "right": ((0, 1, 0), (0, 0, 1)),
    "back": ((-1, 0, 0), (0, 0, 1)),
    "bottom": ((1, 0, 0), (0, -1, 0)),
    "left": ((0, -1, 0), (0, 0, 1)),
}
BASE_FRAME_PROBS = {"top": 0.52, "front": 0.30, "right": 0.10, "back": 0.035, "bottom": 0.025,
                    "left": 0.02}
P_FRAME_TURNED = 0.04       # the base frame turned about its normal
P_FRAME_OBLIQUE = 0.02      # the base frame in a random orientation
# Extent types of the base (real pairs: one-sided 94%, symmetric 4.3%, two-sided 1.8%).
BASE_EXTENT_PROBS = (0.92, 0.05, 0.03)
P_NEGATIVE_BASE = 0.2       # a base extruded against its normal (real: 22% of e1 < 0)
# Operations of the features after the base (real: join 65%, cut 30%, new body 5%).
P_CHILD_JOIN, P_CHILD_CUT = 0.645, 0.355
P_NEW_BODY_OP = 0.045       # an additive feature written as a new body (fused all the same)
P_INTERSECT = 0.012         # a model that ends with an intersection
# Outer shapes of a profile, weighted toward the real Line/Arc/Circle mix (76/12/12% of
# curves; 37% of loops are circles).
SHAPE_PROBS = {"rect": 0.31, "circle": 0.18, "rounded_rect": 0.09, "chamfer_rect": 0.04,
               "polygon": 0.06, "slot": 0.05, "l_shape": 0.04, "t_shape": 0.025,
               "u_shape": 0.03, "cross": 0.02, "arch": 0.03, "d_shape": 0.03,
               "sector": 0.015, "star": 0.03, "rounded_l": 0.02}
P_BASE_HOLES = 0.30         # a base profile with inner loops (real: 22% of profiles)
P_CHILD_HOLES = 0.15
P_TOP_CAP = 0.75           # a feature on a prism's far cap rather than its near one
P_BELOW_SAME_FRAME = 0.7    # a feature below a prism sketched in its frame, extruded backwards
MAX_TRIES = 25              # draws per model before generate_model gives up

# Relative tolerances of the geometry checks (of a profile's size).
_EPS = 1e-9


# --- frames ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Frame:
    """A right-handed sketch frame in world space: ``origin`` and unit ``x``, ``y``; ``n`` = x cross y."""

    origin: np.ndarray
    x: np.ndarray
    y: np.ndarray

    @property
    def n(self) -> np.ndarray:
        return np.cross(self.x, self.y)

    def world(self, u: float, v: float, h: float = 0.0) -> np.ndarray:
        return self.origin + u * self.x + v * self.y + h * self.n

    def at(self, h: float) -> "Frame":
        """The same frame moved by ``h`` along its normal."""
        return Frame(self.origin + h * self.n, self.x, self.y)

    def flipped(self) -> "Frame":
        """The frame facing the other way: y and n negated (a point (u, v) becomes (u, -v))."""
        return Frame(self.origin, self.x, -self.y)

    def rebased(self) -> tuple["Frame", np.ndarray]:
        """Onshape's frame of a sketch on this plane: its origin is the point of the plane
        nearest the world origin. Returns it and the shift to add to this frame's 2D points."""
        n = self.n
        origin = n * float(np.dot(n, self.origin))
        d = self.origin - origin
        return Frame(origin, self.x, self.y), np.array([np.dot(d, self.x), np.dot(d, self.y)])


def _standard_frame(name: str, origin=(0.0, 0.0, 0.0)) -> Frame:
    x, y = STANDARD_FRAMES[name]
    return Frame(np.asarray(origin, float), np.asarray(x, float), np.asarray(y, float))


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# --- 2D regions --------------------------------------------------------------------------

Curve = Line | Arc | Circle


def _rot2(p: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


def _map_curve(c: Curve, fn: Callable[[np.ndarray], np.ndarray], mirror: bool = False) -> Curve:
    """``c`` with every point mapped by the rigid motion ``fn`` (a reflection if ``mirror``)."""
    if isinstance(c, Circle):
        return Circle(fn(c.center), c.radius)
    if isinstance(c, Line):
        return Line(fn(c.start), fn(c.end))
    return Arc(fn(c.start), fn(c.end), fn(c.center), c.radius, c.sweep, c.ccw != mirror)


def _map_loop(loop: list[Curve], fn, mirror: bool = False) -> list[Curve]:
    # Map each shared end point once, so consecutive curves keep sharing the same point.
    cache: dict[int, np.ndarray] = {}

    def f(p):
        if id(p) not in cache:
            cache[id(p)] = fn(p)
        return cache[id(p)]
    return [_map_curve(c, f, mirror) for c in loop]


def _sample_curve(c: Curve, n: int = 24) -> np.ndarray:
    """(n, 2) points along ``c`` (end excluded, so loops do not repeat points)."""
    t = np.arange(n) / n
    if isinstance(c, Line):
        return c.start + t[:, None] * (c.end - c.start)
    if isinstance(c, Circle):
        a = 2 * np.pi * t
        return c.center + c.radius * np.stack([np.cos(a), np.sin(a)], 1)
    a0 = math.atan2(c.start[1] - c.center[1], c.start[0] - c.center[0])
    a = a0 + (1 if c.ccw else -1) * c.sweep * t
    return c.center + c.radius * np.stack([np.cos(a), np.sin(a)], 1)


def _loop_points(loop: list[Curve]) -> np.ndarray:
    return np.concatenate([_sample_curve(c) for c in loop])


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    """Point in polygon (crossing number)."""
    x, y = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    cross = (y > p[1]) != (y2 > p[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x + (p[1] - y) * (x2 - x) / (y2 - y)
    return bool(np.count_nonzero(cross & (p[0] < xi)) % 2)


def _seg_distance(p: np.ndarray, poly: np.ndarray) -> float:
    """Distance from ``p`` to the closed polyline ``poly``."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    d = a + t[:, None] * ab - p
    return float(np.sqrt(np.min(np.einsum("ij,ij->i", d, d))))


@dataclass
class Region:
    """One profile in a sketch frame: ``loops[0]`` is the outer loop, the others are holes.

    ``safe`` is a disk of material (centre, radius) that later features stand on or cut into;
    ``rect`` is (cx, cy, half_w, half_h, inset) when the outer loop is an upright rectangle
    (its sides are flat faces of the extruded prism except for ``inset`` at each corner).
    """

    loops: list[list[Curve]]
    safe: tuple[np.ndarray, float] | None
    rect: tuple[float, float, float, float, float] | None = None

    def n_rows(self) -> int:
        return sum(1 + len(lp) for lp in self.loops)

    def moved(self, offset) -> "Region":
        off = np.asarray(offset, float)
        loops = [_map_loop(lp, lambda p: p + off) for lp in self.loops]
        safe = None if self.safe is None else (self.safe[0] + off, self.safe[1])
        rect = None if self.rect is None else (self.rect[0] + off[0], self.rect[1] + off[1], *self.rect[2:])
        return Region(loops, safe, rect)

    def mirrored(self) -> "Region":
        """(u, v) -> (u, -v): the region seen from a flipped frame."""
        fn = lambda p: np.array([p[0], -p[1]])  # noqa: E731
        loops = [_map_loop(lp, fn, mirror=True) for lp in self.loops]
        safe = None if self.safe is None else (fn(self.safe[0]), self.safe[1])
        rect = None if self.rect is None else (self.rect[0], -self.rect[1], *self.rect[2:])
        return Region(loops, safe, rect)

    def bbox(self) -> np.ndarray:
        boxes = np.stack([c.bbox() for c in self.loops[0]])
        return np.stack([boxes[:, 0].min(0), boxes[:, 1].max(0)])


class _Clearance:
    """Distances from points to a profile's boundary (sampled), and inside-material tests."""

    def __init__(self, outer: list[Curve], holes: Sequence[list[Curve]] = ()):
        self.outer = _loop_points(outer)
        self.holes = [_loop_points(h) for h in holes]

    def __call__(self, p: np.ndarray) -> float:
        """Distance to the nearest boundary if ``p`` is in the material, else -1."""
        if not _inside(p, self.outer) or any(_inside(p, h) for h in self.holes):
            return -1.0
        return min([_seg_distance(p, self.outer)] + [_seg_distance(p, h) for h in self.holes])


# --- outer loops -------------------------------------------------------------------------

def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.hypot(*v)


def _corner_loop(verts: Sequence[Sequence[float]], corners: Sequence[tuple[str, float]] | None = None
                 ) -> list[Curve]:
    """A closed loop through the polygon ``verts`` (counter-clockwise), each corner left sharp,
    rounded (``("fillet", radius)``, concave corners too) or cut (``("chamfer", distance)``);
    corner sizes are capped so that no edge is used up."""
    P = [np.asarray(v, float) for v in verts]
    corners = list(corners) if corners is not None else [("sharp", 0.0)] * len(P)
    # rounding to the grid can merge neighbours: keep one of each run of equal vertices
    scale = max(float(np.max(np.abs(np.stack(P)))), 1e-300)
    keep = [i for i in range(len(P)) if np.hypot(*(P[i] - P[i - 1])) > 1e-9 * scale]
    P, corners = [P[i] for i in keep], [corners[i] for i in keep]
    n = len(P)
    if n < 3:
        raise _Degenerate("polygon with fewer than 3 distinct vertices")
    lengths = [float(np.hypot(*(P[(i + 1) % n] - P[i]))) for i in range(n)]
    d_in = [_unit(P[i] - P[i - 1]) for i in range(n)]
    d_out = [_unit(P[(i + 1) % n] - P[i]) for i in range(n)]
    phi = [math.atan2(d_in[i][0] * d_out[i][1] - d_in[i][1] * d_out[i][0], float(np.dot(d_in[i], d_out[i])))
           for i in range(n)]
    t = []
    for i, (kind, size) in enumerate(corners):
        if kind == "sharp" or size <= 0 or abs(phi[i]) < 1e-6:
            t.append(0.0)
            continue
        ti = size * math.tan(abs(phi[i]) / 2) if kind == "fillet" else size
        t.append(min(ti, 0.45 * lengths[i - 1], 0.45 * lengths[i]))
    T1 = [P[i] - d_in[i] * t[i] if t[i] > 0 else P[i] for i in range(n)]
    T2 = [P[i] + d_out[i] * t[i] if t[i] > 0 else T1[i] for i in range(n)]
    curves: list[Curve] = []
    for i in range(n):
        kind = corners[i][0]
        if t[i] > 0:
            if kind == "fillet":
                r = t[i] / math.tan(abs(phi[i]) / 2)
                left = np.array([-d_in[i][1], d_in[i][0]])
                center = T1[i] + r * math.copysign(1.0, phi[i]) * left
                curves.append(Arc(T1[i], T2[i], center, r, abs(phi[i]), phi[i] > 0))
            else:
                curves.append(Line(T1[i], T2[i]))
        curves.append(Line(T2[i], T1[(i + 1) % n]))
    return curves


def _circle_loop(center, r) -> list[Curve]:
    return [Circle(np.asarray(center, float), float(r))]


def _slot_loop(a: float, r: float) -> list[Curve]:
    """An obround: centres (-a, 0), (a, 0), radius r."""
    A, B, C, D = (np.array(p, float) for p in ((-a, -r), (a, -r), (a, r), (-a, r)))
    return [Line(A, B), Arc(B, C, np.array([a, 0.0]), r, math.pi, True),
            Line(C, D), Arc(D, A, np.array([-a, 0.0]), r, math.pi, True)]


def _arch_loop(b: float, hr: float) -> list[Curve]:
    """A rectangle 2b x hr with a half disc of radius b on top (a tab)."""
    A, B, C, D = (np.array(p, float) for p in ((-b, 0), (b, 0), (b, hr), (-b, hr)))
    return [Line(A, B), Line(B, C), Arc(C, D, np.array([0.0, hr]), b, math.pi, True), Line(D, A)]


def _d_loop(R: float, c: float, double: bool) -> list[Curve]:
    """A disc of radius R with a flat at y = -c (and at y = +c if ``double``)."""
    s = math.sqrt(R * R - c * c)
    if not double:
        P0, P1 = np.array([-s, -c]), np.array([s, -c])
        return [Line(P0, P1), Arc(P1, P0, np.zeros(2), R, math.pi + 2 * math.asin(c / R), True)]
    P0, P1, P2, P3 = (np.array(p, float) for p in ((-s, -c), (s, -c), (s, c), (-s, c)))
    sweep = 2 * math.asin(c / R)
    return [Line(P0, P1), Arc(P1, P2, np.zeros(2), R, sweep, True),
            Line(P2, P3), Arc(P3, P0, np.zeros(2), R, sweep, True)]


def _sector_loop(R: float, beta: float) -> list[Curve]:
    O, A, B = np.zeros(2), np.array([R, 0.0]), R * np.array([math.cos(beta), math.sin(beta)])
    return [Line(O, A), Arc(A, B, np.zeros(2), R, beta, True), Line(B, O)]


class _Grid:
    """Round dimensions: multiples of a step that suits the part's size (0.5 mm at 5 cm)."""

    def __init__(self, size: float):
        self.step = 10.0 ** math.floor(math.log10(size)) / 20

    def __call__(self, v: float, minimum: int = 1) -> float:
        return max(minimum, round(v / self.step)) * self.step


@dataclass
class _Shape:
    outer: list[Curve]
    centers: list[np.ndarray]            # where a hole or a later feature naturally sits
    rect: tuple[float, float, float, float, float] | None = None
    hole_sites: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (centre, max r)
    ring: tuple[np.ndarray, float] | None = None   # a circular outer loop: (centre, radius)


def _pick(rng: np.random.Generator, probs: dict[str, float]) -> str:
    keys = list(probs)
    p = np.array([probs[k] for k in keys], float)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


class _Degenerate(Exception):
    """A drawn shape that came out degenerate (the caller draws another)."""


# Shapes with small details need this many grid steps of half-extent; smaller ones become
# rectangles (their details would round away).
_DETAILED_MIN_STEPS = 8


def _outer_shape(rng: np.random.Generator, kind: str, R: float, g: _Grid) -> _Shape:
    """An outer loop of about ``R`` half-extent, centred near the origin."""
    u = rng.uniform
    if kind not in ("rect", "circle") and R < _DETAILED_MIN_STEPS * g.step:
        kind = "rect"
    if kind in ("rect", "rounded_rect", "chamfer_rect"):
        hw = g(R)
        hh = g(R * u(0.15, 1.0))
        if rng.random() < 0.5:
            hw, hh = hh, hw
        verts = [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
        inset = 0.0
        corners = None
        sites = []
        if kind != "rect":
            size = g(min(hw, hh) * u(0.15, 0.8))
            size = min(size, 0.9 * min(hw, hh))
            which = [True] * 4 if rng.random() < 0.7 else ([False, False, True, True] if rng.random() < 0.5
                                                            else [True, True, False, False])
            treat = "fillet" if kind == "rounded_rect" else "chamfer"
            corners = [(treat, size) if w else ("sharp", 0.0) for w in which]
            inset = size
            if kind == "rounded_rect":
                sites = [(np.array([sx * (hw - size), sy * (hh - size)]), 0.7 * size)
                         for (sx, sy), w in zip(((-1, -1), (1, -1), (1, 1), (-1, 1)), which) if w]
        m = max(inset, 0.25 * min(hw, hh))
        if not sites:
            sites = [(np.array([sx * (hw - m), sy * (hh - m)]), 0.6 * m)
                     for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        return _Shape(_corner_loop(verts, corners), [np.zeros(2)], (0.0, 0.0, hw, hh, inset), sites)
    if kind == "circle":
        r = g(R)
        return _Shape(_circle_loop((0, 0), r), [np.zeros(2)], ring=(np.zeros(2), r))
    if kind == "polygon":
        n = int(rng.choice([3, 5, 6, 8], p=[0.2, 0.15, 0.5, 0.15]))
        r = g(R)
        phase = rng.choice([0.0, math.pi / n, u(0, 2 * math.pi)], p=[0.45, 0.35, 0.2])
        verts = [r * np.array([math.cos(phase + 2 * math.pi * k / n), math.sin(phase + 2 * math.pi * k / n)])
                 for k in range(n)]
        corners = None
        if rng.random() < 0.15:
            corners = [("fillet", g(r * u(0.1, 0.3)))] * n
        return _Shape(_corner_loop(verts, corners), [np.zeros(2)], ring=(np.zeros(2), r * math.cos(math.pi / n)))
    if kind == "slot":
        a = g(R * u(0.4, 0.8))
        r = g(min(R - a, R * u(0.15, 0.5)))
        return _Shape(_slot_loop(a, r), [np.zeros(2), np.array([-a, 0.0]), np.array([a, 0.0])],
                      hole_sites=[(np.array([-a, 0.0]), 0.6 * r), (np.array([a, 0.0]), 0.6 * r)])
    if kind in ("l_shape", "rounded_l"):
        w, h = g(2 * R), g(2 * R * u(0.4, 1.0))
        a, b = g(w * u(0.2, 0.5)), g(h * u(0.2, 0.5))
        verts = [(0, 0), (w, 0), (w, b), (a, b), (a, h), (0, h)]
        corners = None
        if kind == "rounded_l":
            fr = g(min(a, b) * u(0.2, 0.6))
            corners = [("sharp", 0.0), ("fillet", fr * rng.integers(0, 2)), ("sharp", 0.0),
                       ("fillet", fr), ("fillet", fr * rng.integers(0, 2)), ("sharp", 0.0)]
        off = -np.array([w, h]) / 2
        shape = _Shape(_corner_loop([np.array(v) + off for v in verts], corners),
                       [np.array([a / 2, b / 2]) + off, np.array([(a + w) / 2, b / 2]) + off,
                        np.array([a / 2, (b + h) / 2]) + off])
        return shape
    if kind == "t_shape":
        w = g(2 * R)
        a, b = g(w * u(0.2, 0.5)), g(w * u(0.15, 0.4))
        hs = g(w * u(0.3, 0.9))
        verts = [(-a / 2, 0), (a / 2, 0), (a / 2, hs), (w / 2, hs), (w / 2, hs + b), (-w / 2, hs + b),
                 (-w / 2, hs), (-a / 2, hs)]
        off = np.array([0.0, -(hs + b) / 2])
        return _Shape(_corner_loop([np.array(v) + off for v in verts]),
                      [np.array([0.0, hs + b / 2]) + off, np.array([0.0, hs / 2]) + off])
    if kind == "u_shape":
        w, h = g(2 * R), g(2 * R * u(0.4, 1.0))
        c, d = g(w * u(0.2, 0.6)), g(h * u(0.3, 0.8))
        d = min(d, h - g.step)       # the notch must not reach the bottom edge
        verts = [(-w / 2, 0), (w / 2, 0), (w / 2, h), (c / 2, h), (c / 2, h - d), (-c / 2, h - d),
                 (-c / 2, h), (-w / 2, h)]
        off = np.array([0.0, -h / 2])
        return _Shape(_corner_loop([np.array(v) + off for v in verts]),
                      [np.array([0.0, (h - d) / 2]) + off, np.array([(w + c) / 4, h / 2]) + off])
    if kind == "cross":
        L, a = g(R), g(R * u(0.2, 0.5))
        verts = [(a, -a), (a, -L), (-a, -L), (-a, -a), (-L, -a), (-L, a), (-a, a), (-a, L), (a, L),
                 (a, a), (L, a), (L, -a)]
        verts = verts[::-1]     # counter-clockwise
        return _Shape(_corner_loop(verts), [np.zeros(2)])
    if kind == "arch":
        b = g(R * u(0.35, 0.7))
        hr = g(R * u(0.5, 1.5))
        off = np.array([0.0, -hr / 2])
        loop = _map_loop(_arch_loop(b, hr), lambda p: p + off)
        return _Shape(loop, [np.array([0.0, hr]) + off, np.array([0.0, hr / 2]) + off],
                      hole_sites=[(np.array([0.0, hr]) + off, 0.6 * b)])
    if kind == "d_shape":
        r = g(R)
        c = g(r * u(0.4, 0.9))
        c = min(c, 0.95 * r)
        return _Shape(_d_loop(r, c, rng.random() < 0.35), [np.zeros(2)])
    if kind == "sector":
        r = g(R)
        beta = math.radians(float(rng.choice([60, 90, 120, 180, 270]) if rng.random() < 0.7 else u(45, 300)))
        mid = beta / 2
        return _Shape(_sector_loop(r, beta), [0.55 * r * np.array([math.cos(mid), math.sin(mid)])])
    if kind == "star":
        k = int(rng.integers(5, 11))
        # irregular but spread out: each vertex between its even share and a random angle
        # (both sorted, so the polygon is star-shaped about the origin: simple)
        jitter = np.sort(rng.uniform(0, 2 * np.pi, k))
        angles = 0.6 * np.linspace(0, 2 * np.pi, k, endpoint=False) + 0.4 * jitter
        radii = [g(R * u(0.55, 1.0)) for _ in range(k)]
        verts = [rr * np.array([math.cos(a), math.sin(a)]) for rr, a in zip(radii, angles)]
        return _Shape(_corner_loop(verts), [np.zeros(2)])
    raise ValueError(f"unknown shape {kind!r}")


def _hole_loop(rng: np.random.Generator, center: np.ndarray, r: float, g: _Grid) -> list[Curve]:
    """An inner loop of radius about ``r`` at ``center``: mostly a circle."""
    kind = _pick(rng, {"circle": 0.75, "rect": 0.1, "hex": 0.07, "slot": 0.08})
    if kind == "circle":
        return _circle_loop(center, r)
    if kind == "rect":
        hw, hh = r * 0.7, r * rng.uniform(0.3, 0.7)
        verts = [center + np.array(p) for p in ((-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh))]
        return _corner_loop(verts)
    if kind == "hex":
        verts = [center + r * np.array([math.cos(k * math.pi / 3), math.sin(k * math.pi / 3)]) for k in range(6)]
        return _corner_loop(verts)
    a = r * 0.55
    rr = r * 0.4
    return _map_loop(_slot_loop(a, rr), lambda p: p + center)


def _with_holes(rng: np.random.Generator, shape: _Shape, g: _Grid, max_loops: int) -> list[list[Curve]]:
    """Inner loops for ``shape``: a centre hole mostly, else corner/end holes or a bolt circle."""
    clear = _Clearance(shape.outer)
    patterns = {"center": 0.62}
    if shape.hole_sites:
        patterns["sites"] = 0.12
    if shape.ring is not None:
        patterns["bolt"] = 0.10
    pattern = _pick(rng, patterns)
    holes: list[tuple[np.ndarray, float]] = []
    if pattern == "center":
        c = max(shape.centers, key=clear)
        room = clear(c)
        if room > 0:
            holes.append((c, g(room * rng.uniform(0.2, 0.65))))
    elif pattern == "sites":
        sites = shape.hole_sites
        if len(sites) > 2 and rng.random() < 0.4:
            sites = sites[:: 2]      # two opposite corners
        r = g(min(m for _, m in sites) * rng.uniform(0.5, 1.0))
        holes = [(c, r) for c, _ in sites]
    else:
        c, R = shape.ring
        k = int(rng.integers(3, 7))
        rho = R * rng.uniform(0.5, 0.7)
        r = g(min(0.6 * (R - rho), 0.6 * rho * math.sin(math.pi / k)) * rng.uniform(0.6, 1.0))
        phase = rng.choice([0.0, math.pi / k])
        holes = [(c + rho * np.array([math.cos(phase + 2 * math.pi * j / k), math.sin(phase + 2 * math.pi * j / k)]), r)
                 for j in range(k)]
        if rng.random() < 0.5:
            holes.append((c, g(rho * 0.5)))
    kept: list[tuple[np.ndarray, float]] = []
    for c, r in holes:
        if len(kept) + 1 >= max_loops or r <= 0:
            break
        # a hole keeps clear of the boundary and of the other holes
        if clear(c) < 1.25 * r + g.step * 0.5:
            continue
        if any(np.hypot(*(c - c2)) < 1.25 * (r + r2) for c2, r2 in kept):
            continue
        kept.append((c, r))
    loops = []
    for c, r in kept:
        loops.append(_circle_loop(c, r) if pattern != "center" else _hole_loop(rng, c, r, g))
    return loops


def _region(rng: np.random.Generator, R: float, g: _Grid, p_holes: float, kinds: dict[str, float] | None = None,
            max_loops: int = M.MAX_N_LOOPS) -> Region | None:
    """A random profile of about ``R`` half-extent near the origin, or None if it came out degenerate."""
    kind = _pick(rng, kinds or SHAPE_PROBS)
    try:
        shape = _outer_shape(rng, kind, R, g)
        holes = _with_holes(rng, shape, g, max_loops) if rng.random() < p_holes else []
    except _Degenerate:
        return None
    rect = shape.rect
    if kind not in ("rect", "rounded_rect", "chamfer_rect", "circle") and rng.random() < 0.25:
        # turned in its plane (a rectangle stays upright: its sides are used as faces)
        angle = float(rng.uniform(0, 2 * np.pi))
        turn = lambda p: _rot2(p, angle)  # noqa: E731
        shape = replace(shape, outer=_map_loop(shape.outer, turn), centers=[turn(c) for c in shape.centers])
        holes = [_map_loop(h, turn) for h in holes]
    return _finish_region([shape.outer] + holes, shape.centers, rect)


def _finish_region(loops: list[list[Curve]], centers: Sequence[np.ndarray],
                   rect=None) -> Region | None:
    """The region of ``loops`` with its safe disk (the best natural centre's clearance)."""
    clear = _Clearance(loops[0], loops[1:])
    outer_only = _Clearance(loops[0])
    cands = [np.asarray(c, float) for c in centers]
    if len(loops) > 1:
        # holes may sit on the natural centres: look around them too
        for c in list(cands):
            room = outer_only(c)
            for frac in (0.35, 0.6, 0.8):
                for k in range(8):
                    a = k * math.pi / 4 + math.pi / 8
                    cands.append(c + frac * room * np.array([math.cos(a), math.sin(a)]))
    best = max(cands, key=clear)
    room = clear(best)
    if room <= 0:
        return None
    return Region(loops, (np.asarray(best, float), 0.9 * room), rect)


def _disk_region(center, r: float, hole: float | None = None) -> Region:
    loops = [_circle_loop(center, r)]
    if hole:
        loops.append(_circle_loop(center, hole))
    safe = (np.asarray(center, float), 0.9 * r) if not hole else (
        np.asarray(center, float) + np.array([(r + hole) / 2, 0.0]), 0.45 * (r - hole))
    return Region(loops, safe)


# --- features ------------------------------------------------------------------------------

def _span(extent_type: int, e1: float, e2: float = 0.0) -> tuple[float, float]:
    """The (lo, hi) offsets along the normal that an extrusion covers: the builder's reading
    (:func:`deepcad_lit.cad.solid.extent_range`), so the generator never disagrees with it."""
    return extent_range(SimpleNamespace(extent_type=extent_type, extent_one=e1, extent_two=e2))


def _symmetric_e1(total: float) -> float:
    """The ``extent_one`` of a symmetric extrusion ``total`` thick."""
    lo, hi = _span(M.SYMMETRIC, 1.0)
    return total / (hi - lo)


def extent_semantics() -> dict[str, list[float]]:
    """The builder's spans of probe extents: what a generated JSON's extents mean. A dataset
    folder records them; one made under other semantics is not resumed."""
    return {"symmetric(1)": list(_span(M.SYMMETRIC, 1.0)), "two_sided(-1,2)": list(_span(M.TWO_SIDED, -1.0, 2.0))}


@dataclass
class Feature:
    """One ExtrudeFeature with its own sketch: ``regions`` in ``frame`` coordinates."""

    frame: Frame
    regions: list[Region]
    operation: int
    extent_type: int
    e1: float
    e2: float = 0.0

    def n_rows(self) -> int:
        return sum(r.n_rows() + 1 for r in self.regions)

    def flipped(self) -> "Feature":
        """The same solid, sketched on the flipped frame (negated normal)."""
        e1, e2 = self.e1, self.e2
        if self.extent_type == M.ONE_SIDED:
            e1 = -e1
        elif self.extent_type == M.TWO_SIDED:
            e1, e2 = e2, e1
        return Feature(self.frame.flipped(), [r.mirrored() for r in self.regions], self.operation,
                       self.extent_type, e1, e2)


@dataclass
class Prism:
    """An additive feature's solid: ``region`` in ``frame`` swept from ``lo`` to ``hi`` along n.
    ``free``: its faces that no later feature has used yet ("hi", "lo", "+u", "-u", "+v", "-v", "mid")."""

    frame: Frame
    region: Region
    lo: float
    hi: float
    free: set[str]

    @property
    def thickness(self) -> float:
        return self.hi - self.lo

    def flipped(self) -> "Prism":
        """The same solid described from the flipped frame."""
        swap = {"hi": "lo", "lo": "hi"}
        return Prism(self.frame.flipped(), self.region.mirrored(), -self.hi, -self.lo,
                     {swap.get(f, f) for f in self.free})

    def world_box(self) -> np.ndarray:
        box2 = self.region.bbox()
        corners = [self.frame.world(u, v, h) for u in box2[:, 0] for v in box2[:, 1] for h in (self.lo, self.hi)]
        c = np.stack(corners)
        return np.stack([c.min(0), c.max(0)])


class _Part:
    """A part under construction: its features, the prisms they add, its row budget."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.size = 10.0 ** float(np.clip(rng.normal(LOG10_SIZE_MEAN, LOG10_SIZE_STD), *LOG10_SIZE_RANGE))
        self.g = _Grid(self.size)
        self.features: list[Feature] = []
        self.prisms: list[Prism] = []
        self.rows = 1              # the EOS row
        self.pairs = 0

    # --- bookkeeping --------------------------------------------------------------------
    def fits(self, feat: Feature) -> bool:
        return (self.rows + feat.n_rows() <= M.MAX_TOTAL_LEN and self.pairs + len(feat.regions) <= M.MAX_N_EXT
                and all(len(lp) + 1 <= M.MAX_N_CURVES for r in feat.regions for lp in r.loops)
                and all(len(r.loops) <= M.MAX_N_LOOPS for r in feat.regions))

    def add(self, feat: Feature, prism: Prism | None = None) -> None:
        self.features.append(feat)
        self.rows += feat.n_rows()
        self.pairs += len(feat.regions)
        if prism is not None:
            self.prisms.append(prism)

    def analytic_box(self) -> np.ndarray:
        boxes = np.stack([p.world_box() for p in self.prisms])
        return np.stack([boxes[:, 0].min(0), boxes[:, 1].max(0)])

    # --- the base -----------------------------------------------------------------------
    def base(self) -> None:
        rng, g = self.rng, self.g
        u = rng.uniform
        frame = _standard_frame(_pick(rng, BASE_FRAME_PROBS))
        r = rng.random()
        if r < P_FRAME_OBLIQUE:
            R = _random_rotation(rng)
            frame = Frame(frame.origin, R @ frame.x, R @ frame.y)
        elif r < P_FRAME_OBLIQUE + P_FRAME_TURNED:
            a = float(rng.choice([math.pi / 2, math.pi, -math.pi / 2, u(0, 2 * math.pi)]))
            frame = Frame(frame.origin, math.cos(a) * frame.x + math.sin(a) * frame.y,
                          -math.sin(a) * frame.x + math.cos(a) * frame.y)
        if rng.random() < 0.25:      # a plane offset from the origin along its normal
            frame = frame.at(g(self.size * u(-0.6, 0.6), minimum=0))
        R = self.size * u(0.55, 1.0)
        region = None
        while region is None or any(len(lp) + 1 > M.MAX_N_CURVES for lp in region.loops):
            region = _region(rng, R, g, P_BASE_HOLES)
        # where the sketch sits in its plane: centred, a corner at the origin, or anywhere
        where = rng.random()
        box = region.bbox()
        if where < 0.3:
            region = region.moved(-box[0])
        elif where < 0.45:
            region = region.moved([g(self.size * u(-0.5, 0.5), 0), g(self.size * u(-0.5, 0.5), 0)])
        t = g(2 * R * 10 ** u(math.log10(0.03), math.log10(1.2)))
        kind = int(rng.choice(3, p=BASE_EXTENT_PROBS))
        if kind == M.ONE_SIDED:
            e1, e2 = (-t if rng.random() < P_NEGATIVE_BASE else t), 0.0
        elif kind == M.SYMMETRIC:
            e1, e2 = _symmetric_e1(t), 0.0
        else:
            e1 = g(t * u(0.2, 0.8))
            e1, e2 = e1, g(max(t - e1, g.step))
        regions = [region]
        # a ring and its disc sketched together and both extruded (Onshape splits
        # concentric circles into two profiles): one disc in the end, two pairs
        if (len(region.loops) == 1 and isinstance(region.loops[0][0], Circle) and rng.random() < 0.06):
            c, rad = region.loops[0][0].center, region.loops[0][0].radius
            inner = g(rad * u(0.3, 0.8))
            if inner < rad:
                regions = [_disk_region(c, rad, inner), _disk_region(c, inner)]
        lo, hi = _span(kind, e1, e2)
        feat = Feature(frame, regions, M.NEW_BODY, kind, e1, e2)
        solid_region = regions[0] if len(regions) == 1 else _disk_region(regions[1].loops[0][0].center,
                                                                         regions[0].loops[0][0].radius)
        free = {"hi", "lo", "mid"} | ({"+u", "-u", "+v", "-v"} if region.rect is not None else set())
        self.add(feat, Prism(frame, solid_region, lo, hi, free))

    # --- faces of a prism ---------------------------------------------------------------
    def cap(self, p: Prism, side: str) -> tuple[Frame, np.ndarray, float]:
        """The frame on a cap (outward normal) and its safe disk in that frame's coordinates."""
        c, r = p.region.safe
        if side == "hi":
            return p.frame.at(p.hi), c.copy(), r
        return p.frame.at(p.lo).flipped(), np.array([c[0], -c[1]]), r

    def side(self, p: Prism, face: str) -> tuple[Frame, np.ndarray, float, float]:
        """A flat side face of a rectangular prism: frame (outward normal), safe disk, depth
        of the prism behind it."""
        cx, cy, hw, hh, inset = p.region.rect
        F = p.frame
        mid_h = (p.lo + p.hi) / 2
        if face in ("+u", "-u"):
            s = 1.0 if face == "+u" else -1.0
            frame = Frame(F.origin + (cx + s * hw) * F.x, s * F.y, F.n)
            span = hh - inset
            c = np.array([s * cy, mid_h])
            depth = 2 * hw
        else:
            s = 1.0 if face == "+v" else -1.0
            frame = Frame(F.origin + (cy + s * hh) * F.y, -s * F.x, F.n)
            span = hw - inset
            c = np.array([-s * cx, mid_h])
            depth = 2 * hh
        return frame, c, 0.9 * min(span, p.thickness / 2), depth

    def _pick_cap(self) -> tuple[Prism, str] | None:
        """A free cap of some prism, the top ones (along their own normal) preferred."""
        cands = [(p, s) for p in self.prisms for s in ("hi", "lo") if s in p.free and p.region.safe]
        if not cands:
            return None
        w = np.array([P_TOP_CAP if s == "hi" else 1 - P_TOP_CAP for _, s in cands])
        return cands[int(self.rng.choice(len(cands), p=w / w.sum()))]

    # --- placing a region ---------------------------------------------------------------
    def placed(self, region: Region, frame: Frame, at: np.ndarray, anchor: np.ndarray | None = None
               ) -> tuple[Frame, Region]:
        """``region`` moved so that ``anchor`` (default: its safe centre) is at ``at`` in
        ``frame``; then the frame rebased to Onshape's origin (the plane point nearest the
        world origin)."""
        region = region.moved(at - (region.safe[0] if anchor is None else anchor))
        frame2, shift = frame.rebased()
        return frame2, region.moved(shift)

    def child_region(self, R: float, p_holes: float = P_CHILD_HOLES, kinds=None) -> Region | None:
        if R < 2 * self.g.step:
            return None
        return _region(self.rng, R, self.g, p_holes, kinds)

    # --- additive features --------------------------------------------------------------
    def boss_on_cap(self, op: int) -> tuple[Feature, Prism | None] | None:
        rng, g = self.rng, self.g
        got = self._pick_cap()
        if got is None:
            return None
        p, side = got
        frame, c, r = self.cap(p, side)
        if rng.random() < 0.3:        # concentric: a cylinder on a cylinder, a shaft on a plate
            rb = g(r / 0.9 * rng.uniform(0.3, 1.0))
            hole = g(rb * rng.uniform(0.3, 0.7)) if rng.random() < 0.15 else None
            region = _disk_region(np.zeros(2), rb, hole if hole and hole < rb else None)
            at, anchor = c, np.zeros(2)
        else:
            region = self.child_region(r * 10 ** rng.uniform(math.log10(0.3), math.log10(1.6)))
            if region is None:
                return None
            ang = rng.uniform(0, 2 * np.pi)
            at, anchor = c + rng.uniform(0, 0.5) * r * np.array([math.cos(ang), math.sin(ang)]), None
        h = g(max(p.thickness, self.size * 0.05) * 10 ** rng.uniform(math.log10(0.15), math.log10(1.5)))
        frame, region = self.placed(region, frame, at, anchor)
        feat = Feature(frame, [region], op, M.ONE_SIDED, h)
        prism = Prism(frame, region, 0.0, h, {"hi", "mid"} | ({"+u", "-u", "+v", "-v"} if region.rect else set()))
        p.free.discard(side)
        if side == "lo" and rng.random() < P_BELOW_SAME_FRAME:
            feat, prism = feat.flipped(), prism.flipped()
        return feat, prism

    def boss_on_side(self, op: int) -> tuple[Feature, Prism | None] | None:
        rng, g = self.rng, self.g
        cands = [(p, f) for p in self.prisms for f in ("+u", "-u", "+v", "-v") if f in p.free]
        if not cands:
            return None
        p, face = cands[int(rng.integers(len(cands)))]
        frame, c, r, _ = self.side(p, face)
        if r < 2 * g.step:
            return None
        region = self.child_region(r * rng.uniform(0.4, 1.1), kinds={"circle": 0.4, "rect": 0.4, "slot": 0.1,
                                                                      "rounded_rect": 0.1})
        if region is None:
            return None
        h = g(self.size * 10 ** rng.uniform(math.log10(0.05), math.log10(0.6)))
        frame, region = self.placed(region, frame, c)
        p.free.discard(face)
        return (Feature(frame, [region], op, M.ONE_SIDED, h),
                Prism(frame, region, 0.0, h, {"hi"} | ({"+u", "-u", "+v", "-v"} if region.rect else set())))

    def _mid_plane(self, p: Prism) -> tuple[Frame, np.ndarray, float, float] | None:
        """A plane through the prism's safe centre, across it: frame, the centre in its
        coordinates (at mid height), the prism's half width along its normal, safe radius."""
        if p.region.safe is None:
            return None
        (su, sv), sr = p.region.safe
        box = p.region.bbox()
        F = p.frame
        mid_h = (p.lo + p.hi) / 2
        # what crosses the prism comes out of two opposite side faces: those are taken
        if self.rng.random() < 0.5:
            p.free -= {"+u", "-u"}
            frame = Frame(F.origin + su * F.x, F.y, F.n)
            return frame, np.array([sv, mid_h]), max(box[1, 0] - su, su - box[0, 0]), sr
        p.free -= {"+v", "-v"}
        frame = Frame(F.origin + sv * F.y, -F.x, F.n)
        return frame, np.array([-su, mid_h]), max(box[1, 1] - sv, sv - box[0, 1]), sr

    def _random_mid_plane(self, accept):
        """A random prism (free mid plane, safe region, ``accept(prism)``) with its mid plane
        (``_mid_plane``'s tuple after the prism), or None."""
        cands = [p for p in self.prisms if "mid" in p.free and p.region.safe and accept(p)]
        if not cands:
            return None
        p = cands[int(self.rng.integers(len(cands)))]
        got = self._mid_plane(p)
        return None if got is None else (p, *got)

    def rib_across(self, op: int) -> tuple[Feature, Prism | None] | None:
        """A bar through a prism, sticking out on both sides (a symmetric extrusion)."""
        rng, g = self.rng, self.g
        got = self._random_mid_plane(lambda p: True)
        if got is None:
            return None
        p, frame, c, half, sr = got
        if rng.random() < 0.5:
            rb = g(min(sr, p.thickness / 2) * rng.uniform(0.4, 0.9))
            region = _disk_region(np.zeros(2), rb)
        else:
            hw = g(min(sr, p.thickness / 2) * rng.uniform(0.3, 0.8))
            hh = g(p.thickness * rng.uniform(0.3, 1.2))
            region = _finish_region([_corner_loop([(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)])], [np.zeros(2)],
                                    (0.0, 0.0, hw, hh, 0.0))
        if region is None or region.safe is None or region.safe[1] <= 0:
            return None
        total = g(2 * half * rng.uniform(1.1, 1.8))
        frame, region = self.placed(region, frame, c)
        p.free.discard("mid")
        lo, hi = _span(M.SYMMETRIC, _symmetric_e1(total), 0.0)
        return (Feature(frame, [region], op, M.SYMMETRIC, _symmetric_e1(total)),
                Prism(frame, region, lo, hi, {"hi", "lo"}))

    def flange(self, op: int) -> tuple[Feature, Prism | None] | None:
        """A second profile in a prism's own sketch plane, extruded over a different span."""
        rng, g = self.rng, self.g
        cands = [p for p in self.prisms if p.region.safe and {"hi", "lo"} & p.free]
        if not cands:
            return None
        p = cands[int(rng.integers(len(cands)))]
        c, r = p.region.safe
        region = self.child_region(r * 10 ** rng.uniform(math.log10(0.6), math.log10(2.2)))
        if region is None:
            return None
        t = g(p.thickness * 10 ** rng.uniform(math.log10(0.3), math.log10(2.0)))
        kind = int(rng.choice(3, p=(0.6, 0.25, 0.15)))
        if kind == M.ONE_SIDED:
            e1, e2 = (t if p.hi > 0 else -t), 0.0
        elif kind == M.SYMMETRIC:
            e1, e2 = _symmetric_e1(t), 0.0
        else:
            e1, e2 = g(t * rng.uniform(0.3, 0.7)), g(t * rng.uniform(0.3, 0.7))
        lo, hi = _span(kind, e1, e2)
        if min(hi, p.hi) - max(lo, p.lo) <= g.step / 2:
            return None               # no overlap with the prism: it would float
        ang = rng.uniform(0, 2 * np.pi)
        at = c + rng.uniform(0, 0.4) * r * np.array([math.cos(ang), math.sin(ang)])
        frame, shift = p.frame.rebased()
        region = region.moved(at - region.safe[0] + shift)
        free = set()
        if hi > p.hi:
            free.add("hi")
        if lo < p.lo:
            free.add("lo")
        if hi >= p.hi:
            p.free.discard("hi")
        if lo <= p.lo:
            p.free.discard("lo")
        # the frame's origin moved by the rebase: the prism keeps the same world span
        return Feature(frame, [region], op, kind, e1, e2), Prism(frame, region, lo, hi, free | {"mid"})

    # --- subtractive features -----------------------------------------------------------
    def _cut_regions(self, r: float, max_profiles: int, through: bool) -> list[Region] | None:
        """Profiles to cut inside a safe disk of radius ``r`` centred at the origin (an
        annular groove only when the cut is blind: cut through, it would free its core)."""
        rng, g = self.rng, self.g
        pattern = _pick(rng, {"hole": 0.4, "pocket": 0.33, "ring": 0.0 if through else 0.07,
                              "pattern": 0.18 if max_profiles >= 2 else 0.0})
        if pattern == "hole":
            rh = g(r * rng.uniform(0.15, 0.75))
            return [_disk_region(np.zeros(2), rh)] if rh < r else None
        if pattern == "ring":
            ro = g(r * rng.uniform(0.5, 0.85))
            ri = g(ro * rng.uniform(0.4, 0.8))
            return [_disk_region(np.zeros(2), ro, ri)] if 0 < ri < ro < r else None
        if pattern == "pocket":
            region = _region(rng, r * rng.uniform(0.35, 0.7), g, 0.0,
                             {"rect": 0.35, "rounded_rect": 0.2, "slot": 0.15, "polygon": 0.15, "d_shape": 0.05,
                              "cross": 0.05, "star": 0.05})
            if region is None:
                return None
            region = region.moved(-region.bbox().mean(0))
            # inside the disk, or a through pocket could cut the part in two
            box = region.bbox()
            if np.max(np.hypot(np.abs(box[:, 0]).max(), np.abs(box[:, 1]).max())) >= r:
                return None
            return [region]
        k = int(min(max_profiles, rng.choice([2, 3, 4, 4, 5, 6])))
        rho = r * rng.uniform(0.45, 0.65)
        rh = g(min(0.3 * r, 0.6 * rho * math.sin(math.pi / k), r - rho) * rng.uniform(0.6, 1.0))
        if rh <= 0 or rho + rh >= r or 2 * rho * math.sin(math.pi / k) <= 2.2 * rh:
            return None
        phase = float(rng.choice([0.0, math.pi / k, math.pi / 4]))
        return [_disk_region(rho * np.array([math.cos(phase + 2 * math.pi * j / k), math.sin(phase + 2 * math.pi * j / k)]), rh)
                for j in range(k)]

    def _depth(self, thickness: float, through_ok: bool = True) -> float:
        """A cut's depth into material ``thickness`` deep: through (to the far face or past
        it) when ``through_ok`` (nothing stands on the far face, which would be freed), or blind."""
        g, u = self.g, self.rng.uniform
        if self.rng.random() < 0.55 and through_ok:
            return g(thickness * (1.0 if self.rng.random() < 0.5 else u(1.05, 1.3)))
        return g(thickness * u(0.2, 0.8))

    def cut_in_cap(self, max_profiles: int) -> tuple[Feature, None] | None:
        rng = self.rng
        got = self._pick_cap()
        if got is None:
            return None
        p, side = got
        frame, c, r = self.cap(p, side)
        d = self._depth(p.thickness, through_ok=("lo" if side == "hi" else "hi") in p.free)
        regions = self._cut_regions(r, max_profiles, through=d >= p.thickness)
        if not regions:
            return None
        frame2, shift = frame.rebased()
        regions = [rg.moved(c + shift) for rg in regions]
        p.free.discard(side)
        if d >= p.thickness:
            p.free.discard("lo" if side == "hi" else "hi")
        feat = Feature(frame2, regions, M.CUT, M.ONE_SIDED, -d)
        if side == "lo" and rng.random() < P_BELOW_SAME_FRAME:
            feat = feat.flipped()
        return feat, None

    def cut_in_side(self, max_profiles: int) -> tuple[Feature, None] | None:
        rng = self.rng
        cands = [(p, f) for p in self.prisms for f in ("+u", "-u", "+v", "-v") if f in p.free]
        if not cands:
            return None
        p, face = cands[int(rng.integers(len(cands)))]
        frame, c, r, depth = self.side(p, face)
        if r < 2 * self.g.step:
            return None
        opposite = {"+u": "-u", "-u": "+u", "+v": "-v", "-v": "+v"}[face]
        d = self._depth(depth, through_ok=opposite in p.free)
        regions = self._cut_regions(r, max_profiles, through=d >= depth)
        if not regions:
            return None
        frame2, shift = frame.rebased()
        regions = [rg.moved(c + shift) for rg in regions]
        p.free.discard(face)
        if d >= depth:
            p.free.discard(opposite)
        return Feature(frame2, regions, M.CUT, M.ONE_SIDED, -d), None

    def cut_across(self, max_profiles: int) -> tuple[Feature, None] | None:
        """A cross hole through a prism, symmetric about the plane through its centre."""
        rng, g = self.rng, self.g
        got = self._random_mid_plane(lambda p: p.thickness >= 4 * g.step)
        if got is None:
            return None
        p, frame, c, half, sr = got
        rh = g(min(0.4 * p.thickness, 0.8 * sr) * rng.uniform(0.4, 1.0))
        if rh >= p.thickness / 2 or rh >= sr:
            return None
        region = _disk_region(np.zeros(2), rh)
        total = g(2 * half * rng.uniform(1.05, 1.3))
        frame, region = self.placed(region, frame, c)
        p.free.discard("mid")
        return Feature(frame, [region], M.CUT, M.SYMMETRIC, _symmetric_e1(total)), None

    def cut_through_plane(self, max_profiles: int) -> tuple[Feature, None] | None:
        """Holes sketched in a prism's own plane, cut through all of it (both ways)."""
        rng, g = self.rng, self.g
        cands = [p for p in self.prisms if p.region.safe and {"hi", "lo"} <= p.free]
        if not cands:
            return None
        p = cands[int(rng.integers(len(cands)))]
        c, r = p.region.safe
        regions = self._cut_regions(r, max_profiles, through=True)
        if not regions:
            return None
        frame, shift = p.frame.rebased()
        regions = [rg.moved(c + shift) for rg in regions]
        over = 1.0 if rng.random() < 0.5 else rng.uniform(1.05, 1.3)
        if p.lo < 0 < p.hi:
            if rng.random() < 0.2:
                kind, e1, e2 = M.SYMMETRIC, _symmetric_e1(g(2 * max(-p.lo, p.hi) * over)), 0.0
            else:
                kind, e1, e2 = M.TWO_SIDED, g(p.hi * over), g(-p.lo * over)
        elif p.lo >= 0:
            kind, e1, e2 = M.ONE_SIDED, g(p.hi * over), 0.0
        else:
            kind, e1, e2 = M.ONE_SIDED, -g(-p.lo * over), 0.0
        p.free.discard("hi")
        p.free.discard("lo")
        return Feature(frame, regions, M.CUT, kind, e1, e2), None

    def intersect_across(self) -> tuple[Feature, None] | None:
        """Trim the part with a cylinder or rounded bar across its base (the part's common
        part with it keeps the base's centre)."""
        rng, g = self.rng, self.g
        p = self.prisms[0]
        got = self._mid_plane(p)
        if got is None or p.thickness < 4 * g.step:
            return None
        frame, c, half, sr = got
        reach = max(p.thickness / 2, sr)
        R = g(reach * rng.uniform(0.8, 1.6))
        region = _disk_region(np.zeros(2), R)
        total = g(2 * half * rng.uniform(1.05, 1.3))
        frame, region = self.placed(region, frame, c)
        for q in self.prisms:
            q.free.clear()
        return Feature(frame, [region], M.INTERSECT, M.SYMMETRIC, _symmetric_e1(total)), None


def _draw_part(rng: np.random.Generator) -> _Part:
    part = _Part(rng)
    part.base()
    target = int(rng.choice(list(N_EXTRUDE_PROBS), p=np.array(list(N_EXTRUDE_PROBS.values())) /
                            sum(N_EXTRUDE_PROBS.values())))
    attempts = 0
    while part.pairs < target and attempts < 40:
        attempts += 1
        left = target - part.pairs
        r = rng.random()
        if r < P_CHILD_JOIN:
            op = M.NEW_BODY if rng.random() < P_NEW_BODY_OP else M.JOIN
            maker = _pick(rng, {"cap": 0.67, "side": 0.14, "rib": 0.05, "flange": 0.14})
            got = {"cap": part.boss_on_cap, "side": part.boss_on_side, "rib": part.rib_across,
                   "flange": part.flange}[maker](op)
        elif r < P_CHILD_JOIN + P_CHILD_CUT:
            maker = _pick(rng, {"cap": 0.6, "side": 0.16, "across": 0.06, "through": 0.18})
            got = {"cap": part.cut_in_cap, "side": part.cut_in_side, "across": part.cut_across,
                   "through": part.cut_through_plane}[maker](left)
        else:
            continue
        if got is None:
            continue
        feat, prism = got
        if not part.fits(feat):
            continue
        part.add(feat, prism)
    if rng.random() < P_INTERSECT and part.pairs < M.MAX_N_EXT:
        got = part.intersect_across()
        if got is not None and part.fits(got[0]):
            part.add(got[0])
    return part


# --- JSON ----------------------------------------------------------------------------------

def _xyz(v) -> dict[str, float]:
    v = np.asarray(v, float)
    if v.shape[0] == 2:
        v = np.array([v[0], v[1], 0.0])
    return {"x": _num(v[0]), "y": _num(v[1]), "z": _num(v[2])}


def _num(x: float) -> float:
    # 12 decimals: metres to the picometre; removes float noise, keeps loops closed.
    return round(float(x), 12) + 0.0


def _axis(v) -> dict[str, float]:
    v = np.asarray(v, float)
    return {"x": float(v[0]) + 0.0, "y": float(v[1]) + 0.0, "z": float(v[2]) + 0.0}


def _curve_json(c: Curve, cid: str) -> dict:
    if isinstance(c, Line):
        return {"type": "Line3D", "start_point": _xyz(c.start), "end_point": _xyz(c.end), "curve": cid}
    if isinstance(c, Circle):
        return {"type": "Circle3D", "center_point": _xyz(c.center), "radius": _num(c.radius),
                "normal": {"x": 0.0, "y": 0.0, "z": 1.0}, "curve": cid}
    # Onshape's arcs run counter-clockwise about the normal from reference_vector, over
    # [start_angle, end_angle]; the reader takes the sense of start_point -> end_point from
    # the arc's mid point, so start/end are written in the loop's order of travel.
    ccw_start = c.start if c.ccw else c.end
    ref = ccw_start - c.center
    ref = ref / np.hypot(*ref)
    return {"type": "Arc3D", "start_point": _xyz(c.start), "end_point": _xyz(c.end),
            "center_point": _xyz(c.center), "radius": _num(c.radius), "start_angle": 0.0,
            "end_angle": float(c.sweep), "normal": {"x": 0.0, "y": 0.0, "z": 1.0},
            "reference_vector": {"x": float(ref[0]), "y": float(ref[1]), "z": 0.0}, "curve": cid}


def _distance(value: float, role: str) -> dict:
    return {"type": "ModelParameter", "role": role, "name": "none", "value": _num(value)}


def _document(features: Sequence[Feature], box: np.ndarray) -> dict:
    entities: dict[str, Any] = {}
    sequence = []
    n_curves = 0
    for k, feat in enumerate(features):
        sketch_id, extrude_id = f"Fsketch{k:02d}", f"Fextrude{k:02d}"
        profiles = {}
        for j, region in enumerate(feat.regions):
            loops = []
            for li, loop in enumerate(region.loops):
                curves = []
                for c in loop:
                    curves.append(_curve_json(c, f"C{n_curves}"))
                    n_curves += 1
                loops.append({"is_outer": li == 0, "profile_curves": curves})
            profiles[f"P{k:02d}{j:02d}"] = {"loops": loops, "properties": {}}
        f = feat.frame
        entities[sketch_id] = {
            "type": "Sketch", "name": f"Sketch {k + 1}", "profiles": profiles, "reference_plane": {},
            "transform": {"origin": _xyz(f.origin), "x_axis": _axis(f.x), "y_axis": _axis(f.y), "z_axis": _axis(f.n)},
        }
        entities[extrude_id] = {
            "type": "ExtrudeFeature", "name": f"Extrude {k + 1}",
            "profiles": [{"profile": pid, "sketch": sketch_id} for pid in profiles],
            "operation": M.EXTRUDE_OPERATIONS[feat.operation],
            "extent_type": M.EXTENT_TYPES[feat.extent_type],
            "extent_one": {"type": "DistanceExtentDefinition", "distance": _distance(feat.e1, "AlongDistance"),
                           "taper_angle": _distance(0.0, "TaperAngle")},
            "extent_two": {"type": "DistanceExtentDefinition", "distance": _distance(feat.e2, "AgainstDistance"),
                           "taper_angle": _distance(0.0, "Side2TaperAngle")},
            "start_extent": {"type": "ProfilePlaneStartDefinition"},
        }
        sequence += [{"index": 2 * k, "type": "Sketch", "entity": sketch_id},
                     {"index": 2 * k + 1, "type": "ExtrudeFeature", "entity": extrude_id}]
    return {"entities": entities, "properties": {"bounding_box": _box_json(box)}, "sequence": sequence}


def _box_json(box: np.ndarray) -> dict:
    return {"type": "BoundingBox3D", "min_point": _axis(box[0]), "max_point": _axis(box[1])}


# --- the public API --------------------------------------------------------------------------

def sample_model(rng: np.random.Generator) -> dict:
    """One draw of the generator, unchecked: a DeepCAD JSON document whose bounding box is the
    analytic union of its additive extrusions' boxes (the solid's box only for purely additive
    models on axis-aligned planes; :func:`finalize_model` writes the true one)."""
    part = _draw_part(rng)
    for k, feat in enumerate(part.features):
        if k > 0 and rng.random() < 0.04:     # now and then sketched from the other side
            part.features[k] = feat.flipped()
    return _document(part.features, part.analytic_box())


def finalize_model(doc: dict, name: str | None = None) -> CADSequence:
    """Check a drawn model and give it its true bounding box, in place.

    The model must parse, build one valid solid (:func:`build_solid`, in model units; every
    extrusion sweeping volume; one connected piece) and convert to a vector within the
    format's limits. ``properties.bounding_box`` becomes the solid's box (OpenCascade's
    optimal box: exact for models without intersection curves, else out by at most the
    kernel's tolerance, 1e-7 model units). Returns the parsed sequence (with that box).
    Raises CADFormatError or InvalidSolidError (naming ``name``) otherwise.
    """
    seq = parse_json(doc, name)
    part = build_solid(seq, name)
    if getattr(part, "skipped_extrusions", 0):
        # the builder passes over extrusions that sweep nothing; a generated one must not
        raise InvalidSolidError(f"degenerate extrusion: {part.skipped_extrusions} sweep no volume", name)
    if len(part.solids()) != 1:
        # a part is one piece (a cut that frees a core, a boss left floating: draw again)
        raise InvalidSolidError(f"disconnected: {len(part.solids())} solids", name)
    bb = part.bounding_box(optimal=True)
    box = np.array([[bb.min.X, bb.min.Y, bb.min.Z], [bb.max.X, bb.max.Y, bb.max.Z]], float)
    if not np.all(np.isfinite(box)) or not np.max(np.abs(box)) > 0:
        raise InvalidSolidError(f"degenerate bounding box {box.tolist()}", name)
    doc["properties"]["bounding_box"] = _box_json(box)
    seq.bbox = box
    seq.to_vector("release")          # within the limits, or CADFormatError
    return seq


@dataclass
class Draw:
    """The outcome of :func:`draw_model`: the document, the draws it took, why the others failed."""

    doc: dict
    tries: int
    rejected: list[str]


def draw_model(rng: np.random.Generator, max_tries: int = MAX_TRIES, name: str | None = None) -> Draw:
    """Draw until a model passes :func:`finalize_model` (at most ``max_tries`` draws)."""
    rejected: list[str] = []
    for tries in range(1, max_tries + 1):
        doc = sample_model(rng)
        try:
            finalize_model(doc, name)
        except CADError as e:
            rejected.append(e.reason)
            continue
        return Draw(doc, tries, rejected)
    raise InvalidSolidError(f"no valid model in {max_tries} draws (last: {rejected[-1]})", name)


def generate_model(rng: np.random.Generator) -> dict:
    """One procedural CAD model as a DeepCAD JSON document (checked; see the module docstring).

    Deterministic in ``rng``'s state. Raises InvalidSolidError if :data:`MAX_TRIES` draws in a
    row fail (never seen in practice).
    """
    return draw_model(rng).doc


def model_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of model ``index`` of the dataset of ``seed``: independent of the others."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def model_id(index: int) -> str:
    """``"XXXX/ID"``: the release's layout, ID eight digits, XXXX its first four."""
    ident = f"{index:08d}"
    return f"{ident[:4]}/{ident}"


# --- files -----------------------------------------------------------------------------------

@dataclass
class ModelResult:
    """One model of a dataset run: its id, its vector's length and extrusions, the draws it took
    (None: found on disk from an earlier run), the reasons of rejected draws, or its error."""

    index: int
    id: str
    n_rows: int = 0
    n_ext: int = 0
    tries: int | None = None
    rejected: list[str] = field(default_factory=list)
    seconds: float = 0.0
    error: str | None = None


def _paths(out: Path, index: int) -> tuple[str, Path, Path]:
    mid = model_id(index)
    return mid, out / "cad_json" / f"{mid}.json", out / "cad_vec" / f"{mid}.h5"


def _vec_result(index: int, mid: str, vec: np.ndarray, **kw) -> ModelResult:
    return ModelResult(index, mid, int(len(vec)), int(np.count_nonzero(vec[:, 0] == M.EXT_IDX)), **kw)


def generate_one(out: str | os.PathLike, seed: int, index: int) -> ModelResult:
    """Model ``index`` of the dataset of ``seed`` into ``out`` (skipped if both files exist)."""
    out = Path(out)
    mid, json_path, vec_path = _paths(out, index)
    if json_path.exists() and vec_path.exists():
        try:
            return _vec_result(index, mid, read_vec(vec_path))
        except CADFormatError:
            pass                      # unreadable: make it again
    t0 = time.perf_counter()
    try:
        draw = draw_model(model_rng(seed, index), name=mid)
        seq = parse_json(draw.doc, mid)
        vec = seq.to_vector("release")
        write_text(json_path, json.dumps(draw.doc, separators=(",", ":")))
        write_vec(vec_path, vec)
    except CADError as e:
        return ModelResult(index, mid, error=str(e), seconds=time.perf_counter() - t0)
    except Exception as e:          # a bug drawing one model fails that model, not the batch
        return ModelResult(index, mid, error=f"{mid}: {type(e).__name__}: {e}",
                           seconds=time.perf_counter() - t0)
    return _vec_result(index, mid, vec, tries=draw.tries, rejected=draw.rejected,
                       seconds=time.perf_counter() - t0)


def _generate_chunk(out: str, seed: int, indices: Sequence[int]) -> list[ModelResult]:
    return [generate_one(out, seed, i) for i in indices]


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _pool(workers: int) -> ProcessPoolExecutor:
    # forkserver: workers fork from a clean process that imported the kernel once (forking a
    # caller that holds threads, e.g. torch's, can copy held locks; spawn re-imports per worker)
    import multiprocessing as mp
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["deepcad_lit.data.procedural"])
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx)


def split_ids(ids: Sequence[str], seed: int) -> dict[str, list[str]]:
    """90/5/5 train/validation/test, shuffled by ``seed``; each list sorted."""
    ids = sorted(ids)
    order = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED])).permutation(len(ids))
    n_val = int(round(0.05 * len(ids)))
    n_test = int(round(0.05 * len(ids)))
    val = sorted(ids[i] for i in order[:n_val])
    test = sorted(ids[i] for i in order[n_val:n_val + n_test])
    train = sorted(ids[i] for i in order[n_val + n_test:])
    return {"train": train, "validation": val, "test": test}


def generate_dataset(out: str | os.PathLike, n: int, seed: int = 0, workers: int | None = None,
                     chunk: int = 8, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Write ``n`` procedural models into ``out`` in the release's layout.

    ``out/cad_json/XXXX/ID.json`` (DeepCAD JSON), ``out/cad_vec/XXXX/ID.h5`` (release
    encoding), ``out/train_val_test_split.json`` (90/5/5, keys train/validation/test, ids
    "XXXX/ID") and ``out/generate_report.json``. Model ``i`` comes from the seed
    (``seed``, ``i``) alone, so the files do not depend on ``workers`` (None: all cores; 0 or
    1: in this process). Every file is written atomically; models already on disk are kept
    (resume); a folder made with another seed or generator version is refused (ValueError).
    ``progress(done, total)`` is called as models finish. Returns the report: counts, speed,
    the share of first draws that were valid, rejection reasons, failures.
    """
    out = Path(out)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "procedural.json"
    # the builder's reading of extents decides what the JSON means: a folder made under
    # another reading is not resumed
    meta = {"generator_version": GENERATOR_VERSION, "seed": int(seed), "extents": extent_semantics()}
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old != meta:
            raise ValueError(f"{out} holds a procedural dataset of {old}, not {meta}: "
                             "choose another folder, or the same seed and generator")
    else:
        write_text(meta_path, json.dumps(meta))
    workers = _default_workers() if workers is None else int(workers)
    t0 = time.perf_counter()
    results: dict[int, ModelResult] = {}

    def done(rs: Iterable[ModelResult]) -> None:
        for r in rs:
            results[r.index] = r
        if progress is not None:
            progress(len(results), n)

    todo = list(range(n))
    if workers <= 1 or n <= chunk:
        for i in todo:
            done([generate_one(out, seed, i)])
    else:
        # A worker killed by the kernel breaks the pool: start a new one for what is left
        # (the files written so far stay), at most three times.
        for _ in range(3):
            todo = [i for i in range(n) if i not in results]
            if not todo:
                break
            try:
                with _pool(workers) as pool:
                    futures = [pool.submit(_generate_chunk, str(out), seed, todo[k:k + chunk])
                               for k in range(0, len(todo), chunk)]
                    for fut in futures:
                        done(fut.result())
            except BrokenProcessPool:
                continue
        for i in range(n):
            if i not in results:
                results[i] = ModelResult(i, model_id(i), error="worker crashed")
    seconds = time.perf_counter() - t0
    ordered = [results[i] for i in range(n)]
    ok = [r for r in ordered if r.error is None]
    split = split_ids([r.id for r in ok], seed)
    write_text(out / "train_val_test_split.json", json.dumps(split, indent=1))
    made = [r for r in ok if r.tries is not None]
    reasons = Counter(_reason_class(x) for r in made for x in r.rejected)
    report = {
        "n": n, "seed": int(seed), "generator_version": GENERATOR_VERSION, "workers": workers,
        "written": len(made), "resumed": len(ok) - len(made), "failed": len(ordered) - len(ok),
        "seconds": seconds, "models_per_s": (len(made) / seconds) if seconds > 0 and made else None,
        "first_draw_valid": (sum(r.tries == 1 for r in made) / len(made)) if made else None,
        "draws": sum(r.tries for r in made),
        "rejections": dict(reasons.most_common()),
        "failures": {r.id: r.error for r in ordered if r.error is not None},
        "split": {k: len(v) for k, v in split.items()},
    }
    write_text(out / "generate_report.json", json.dumps(report, indent=1))
    report["results"] = ordered
    return report


def _reason_class(reason: str) -> str:
    return reason.split(":", 1)[0].split(" (", 1)[0].strip()


# --- statistics beside the real data's ---------------------------------------------------------

def vector_statistics(vectors: Iterable[np.ndarray]) -> dict[str, Any]:
    """Per-model statistics of (N, 17) vectors: ``seq_len`` (rows incl. the EOS), ``n_ext``,
    ``loops_per_profile``, ``curves`` (Line/Arc/Circle counts), ``operations``,
    ``extent_types``."""
    seq_len, n_ext, loops = [], [], []
    curves: Counter = Counter()
    ops: Counter = Counter()
    extents: Counter = Counter()
    for vec in vectors:
        vec = np.asarray(vec)
        cmds = vec[:, 0]
        eos = np.flatnonzero(cmds == M.EOS_IDX)
        end = int(eos[0]) + 1 if eos.size else len(vec)
        vec, cmds = vec[:end], cmds[:end]
        seq_len.append(end)
        n_ext.append(int(np.count_nonzero(cmds == M.EXT_IDX)))
        n_loops = 0
        for row in vec:
            c = int(row[0])
            if c == M.SOL_IDX:
                n_loops += 1
            elif c == M.EXT_IDX:
                loops.append(n_loops)
                n_loops = 0
                ops[int(row[M.COL["b"]])] += 1
                extents[int(row[M.COL["u"]])] += 1
            elif c in M.CURVE_COMMANDS:
                curves[M.COMMANDS[c]] += 1
    return {"seq_len": np.asarray(seq_len), "n_ext": np.asarray(n_ext), "loops_per_profile": np.asarray(loops),
            "curves": {k: curves.get(k, 0) for k in ("Line", "Arc", "Circle")},
            "operations": {M.EXTRUDE_OPERATIONS[k]: ops.get(k, 0) for k in range(len(M.EXTRUDE_OPERATIONS))},
            "extent_types": {M.EXTENT_TYPES[k]: extents.get(k, 0) for k in range(len(M.EXTENT_TYPES))}}


def _load_vector(path: str) -> np.ndarray | None:
    try:
        return load_json(path).to_vector("release")
    except CADError:
        return None


def reference_statistics(json_dir: str | os.PathLike, max_files: int | None = None,
                         workers: int | None = None) -> dict[str, Any]:
    """:func:`vector_statistics` of the real models in ``json_dir`` that convert (every
    ``len // max_files``-th file when ``max_files`` is given); ``n_files``, ``n_converted``."""
    files = sorted(str(p) for p in Path(json_dir).glob("*.json"))
    if max_files is not None and len(files) > max_files:
        files = files[:: math.ceil(len(files) / max_files)]
    workers = _default_workers() if workers is None else workers
    if workers > 1 and len(files) > 64:
        with _pool(workers) as pool:
            vecs = list(pool.map(_load_vector, files, chunksize=32))
    else:
        vecs = [_load_vector(f) for f in files]
    kept = [v for v in vecs if v is not None]
    stats = vector_statistics(kept)
    stats.update(n_files=len(files), n_converted=len(kept))
    return stats


SEQ_LEN_BINS = (0, 5, 8, 11, 15, 20, 25, 30, 40, 50, 61)


def histograms(stats: dict[str, Any]) -> dict[str, np.ndarray]:
    """Shares (summing to 1) of sequence length over :data:`SEQ_LEN_BINS` and of the
    extrusion count 1..10."""
    seq, ext = stats["seq_len"], stats["n_ext"]
    n = max(len(seq), 1)
    return {"seq_len": np.histogram(seq, bins=SEQ_LEN_BINS)[0] / n,
            "n_ext": np.array([np.count_nonzero(ext == k) for k in range(1, M.MAX_N_EXT + 1)]) / n}


def curve_shares(stats: dict[str, Any]) -> dict[str, float]:
    total = max(sum(stats["curves"].values()), 1)
    return {k: v / total for k, v in stats["curves"].items()}


def format_comparison(generated: dict[str, Any], real: dict[str, Any] | None = None) -> str:
    """The histograms and mixes of ``generated`` beside those of ``real`` (if given), as text."""
    hg = histograms(generated)
    hr = histograms(real) if real is not None else None
    head = "  generated" + ("       real" if real is not None else "")
    lines = [f"models: {len(generated['seq_len'])}" + (f" generated, {len(real['seq_len'])} real" if real else "")]

    def col(name, k, fmt="{:>10.1%}"):
        s = fmt.format(hg[name][k])
        return s + (fmt.format(hr[name][k]) if hr is not None else "")
    lines.append("sequence length (rows incl. EOS)" + head)
    for k in range(len(SEQ_LEN_BINS) - 1):
        lo, hi = SEQ_LEN_BINS[k], SEQ_LEN_BINS[k + 1] - 1
        lines.append(f"  {lo:>2}-{hi:<2}                          " + col("seq_len", k))
    lines.append("extrusions per model                " + head.strip().rjust(len(head) - 2))
    for k in range(M.MAX_N_EXT):
        lines.append(f"  {k + 1:>2}                             " + col("n_ext", k))

    def summary(s):
        lp = s["loops_per_profile"]
        cs = curve_shares(s)
        return (f"len mean {np.mean(s['seq_len']):.1f} median {np.median(s['seq_len']):.0f}; "
                f"ext mean {np.mean(s['n_ext']):.2f}; loops/profile 1: {np.mean(lp == 1):.0%} 2: {np.mean(lp == 2):.0%} "
                f"3+: {np.mean(lp >= 3):.0%}; curves L/A/C {cs['Line']:.0%}/{cs['Arc']:.0%}/{cs['Circle']:.0%}")
    lines.append("generated: " + summary(generated))
    if real is not None:
        lines.append("real:      " + summary(real))
    return "\n".join(lines)
