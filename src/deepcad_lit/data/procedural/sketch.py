"""The sketch helpers every family of features shares: frames in world space, curves and
loops moved as rigid motions, regions (profiles with their safe disk of material), clearance
tests, the outer-loop primitives (polygons with filleted or chamfered corners, circles,
slots, arches, D-shapes, sectors), the grid of round dimensions, weighted picks."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from deepcad_lit.cad.curves import Arc, Circle, Line

from .distributions import STANDARD_FRAMES


# --- frames ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Frame:
    """A right-handed sketch frame in world space: ``origin`` and unit ``x``, ``y``; ``n`` = x cross y."""

    origin: np.ndarray
    x: np.ndarray
    y: np.ndarray

    @property
    def n(self) -> np.ndarray:
        # np.cross's products and differences, on floats (a tenth of its cost on 3-vectors)
        (x0, x1, x2), (y0, y1, y2) = self.x.tolist(), self.y.tolist()
        return np.array([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0])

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


#: points a curve is sampled at for clearance tests, and their parameters along it
N_SAMPLES = 24
_T = np.arange(N_SAMPLES) / N_SAMPLES
_UNIT_CIRCLE = np.stack([np.cos(2 * np.pi * _T), np.sin(2 * np.pi * _T)], 1)


def _sample_curve(c: Curve) -> np.ndarray:
    """(N_SAMPLES, 2) points along ``c`` (end excluded, so loops do not repeat points)."""
    if isinstance(c, Line):
        return c.start + _T[:, None] * (c.end - c.start)
    if isinstance(c, Circle):
        return c.center + c.radius * _UNIT_CIRCLE
    a0 = math.atan2(c.start[1] - c.center[1], c.start[0] - c.center[0])
    a = a0 + (1 if c.ccw else -1) * c.sweep * _T
    return c.center + c.radius * np.stack([np.cos(a), np.sin(a)], 1)


def _loop_points(loop: list[Curve]) -> np.ndarray:
    return np.concatenate([_sample_curve(c) for c in loop])


class _Polygon:
    """A loop's sampled points as a closed polygon, its edges ready for many points at once."""

    def __init__(self, points: np.ndarray):
        self.x, self.y = points[:, 0], points[:, 1]
        after = np.concatenate([points[1:], points[:1]])          # each point's next one
        self.y2 = after[:, 1]
        self.dx, self.dy = after[:, 0] - self.x, self.y2 - self.y    # the edges
        self.dd = np.maximum(self.dx * self.dx + self.dy * self.dy, 1e-300)

    def inside(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Which points (``px``, ``py``: (k, 1) each) lie in it (crossing number): (k,) bools."""
        cross = (self.y > py) != (self.y2 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = self.x + (py - self.y) * self.dx / self.dy
        return np.count_nonzero(cross & (px < xi), axis=1) % 2 == 1

    def distance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Distances of the points to its boundary: (k,)."""
        dx, dy = px - self.x, py - self.y
        t = np.clip((dx * self.dx + dy * self.dy) / self.dd, 0, 1)
        ex, ey = self.x + t * self.dx - px, self.y + t * self.dy - py
        return np.sqrt(np.min(ex * ex + ey * ey, axis=1))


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
        boxes = np.array([c.bbox() for c in self.loops[0]])
        return np.array([boxes[:, 0].min(0), boxes[:, 1].max(0)])


class _Clearance:
    """Distances from points to a profile's boundary (sampled), and inside-material tests."""

    def __init__(self, outer: list[Curve], holes: Sequence[list[Curve]] = ()):
        self.outer = _Polygon(_loop_points(outer))
        self.holes = [_Polygon(_loop_points(h)) for h in holes]

    def outer_only(self) -> "_Clearance":
        """The same outer loop without the holes."""
        out = _Clearance.__new__(_Clearance)
        out.outer, out.holes = self.outer, []
        return out

    def many(self, points: Sequence[np.ndarray]) -> np.ndarray:
        """:meth:`__call__` of each of ``points``, at once."""
        pts = np.asarray(points, float).reshape(-1, 2)
        px, py = pts[:, :1], pts[:, 1:]
        inside = self.outer.inside(px, py)
        for h in self.holes:
            inside &= ~h.inside(px, py)
        room = np.full(len(pts), -1.0)
        if inside.any():
            px, py = px[inside], py[inside]
            room[inside] = np.min([lp.distance(px, py) for lp in [self.outer, *self.holes]],
                                  axis=0)
        return room

    def __call__(self, p: np.ndarray) -> float:
        """Distance to the nearest boundary if ``p`` is in the material, else -1."""
        return float(self.many([p])[0])

    def best(self, points: Sequence[np.ndarray]) -> tuple[np.ndarray, float]:
        """The first of ``points`` with the most room, and its room (``max(points, key=self)``)."""
        room = self.many(points)
        k = int(np.argmax(room))
        return points[k], float(room[k])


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
    scale = max(float(np.max(np.abs(np.array(P)))), 1e-300)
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


#: the keys and cumulative shares of each table of weights :func:`_pick` has drawn from
_PICK_CDF: dict[tuple, tuple[list[str], np.ndarray]] = {}


def _pick(rng: np.random.Generator, probs: dict[str, float]) -> str:
    """A key of ``probs`` drawn with its weight: ``rng.choice(len(probs), p=shares)``'s draw
    (one uniform, searched in the cumulative shares), the shares summed once a table."""
    table = _PICK_CDF.get(key := tuple(probs.items()))
    if table is None:
        keys = list(probs)
        p = np.array([probs[k] for k in keys], float)
        cdf = (p / p.sum()).cumsum()
        cdf /= cdf[-1]
        table = _PICK_CDF[key] = (keys, cdf)
    return table[0][int(table[1].searchsorted(rng.random(), side="right"))]


class _Degenerate(Exception):
    """A drawn shape that came out degenerate (the caller draws another)."""


# --- regions from loops -----------------------------------------------------------------------

#: the eight directions around a natural centre where :func:`_finish_region` looks for room
_AROUND = [np.array([math.cos(a), math.sin(a)])
           for a in (k * math.pi / 4 + math.pi / 8 for k in range(8))]


def _finish_region(loops: list[list[Curve]], centers: Sequence[np.ndarray],
                   rect=None) -> Region | None:
    """The region of ``loops`` with its safe disk (the best natural centre's clearance)."""
    clear = _Clearance(loops[0], loops[1:])
    cands = [np.asarray(c, float) for c in centers]
    if len(loops) > 1:
        # holes may sit on the natural centres: look around them too
        rooms = clear.outer_only().many(cands).tolist()
        for c, room in zip(list(cands), rooms):
            for frac in (0.35, 0.6, 0.8):
                cands += [c + frac * room * d for d in _AROUND]
    best, room = clear.best(cands)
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
