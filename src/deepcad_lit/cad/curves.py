"""2D curves, loops and profiles in a sketch plane's local frame.

Units are whatever the caller's are (model units from JSON, normalised units after decoding).
A loop is a closed chain: each curve starts where the previous one ends. The canonical order
of format.md section 3 step 1 (counter-clockwise, starting at the bottom-left-most curve
start, loops sorted by the bottom-left corner of their bounding boxes) is made by
:func:`canonical_loop` and :func:`canonical_profile`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Union

import numpy as np

from .errors import CADFormatError

# Points closer than this (relative to the loop's size) are the same point when chaining.
CHAIN_RTOL = 1e-5
CHAIN_ATOL = 1e-8


def _rot(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@dataclass
class Line:
    start: np.ndarray
    end: np.ndarray

    def reversed(self) -> "Line":
        return Line(self.end, self.start)

    def transformed(self, offset: np.ndarray, scale: float) -> "Line":
        """(p + offset) * scale, the order of operations the release uses."""
        return Line((self.start + offset) * scale, (self.end + offset) * scale)

    def bbox(self) -> np.ndarray:
        return np.array([np.minimum(self.start, self.end), np.maximum(self.start, self.end)])

    def signed_area_term(self) -> float:
        """This curve's share of the loop's signed area (shoelace / Green's theorem)."""
        return 0.5 * float(self.start[0] * self.end[1] - self.end[0] * self.start[1])

    def start_direction(self) -> np.ndarray:
        return self.end - self.start

    def end_direction(self) -> np.ndarray:
        return self.end - self.start


@dataclass
class Arc:
    """A circular arc traversed from ``start`` to ``end``, counter-clockwise iff ``ccw``."""

    start: np.ndarray
    end: np.ndarray
    center: np.ndarray
    radius: float
    sweep: float          # radians, in (0, 2 pi)
    ccw: bool

    @property
    def mid(self) -> np.ndarray:
        half = self.sweep / 2 if self.ccw else -self.sweep / 2
        return self.center + _rot(self.start - self.center, half)

    def reversed(self) -> "Arc":
        return replace(self, start=self.end, end=self.start, ccw=not self.ccw)

    def transformed(self, offset: np.ndarray, scale: float) -> "Arc":
        return replace(self, start=(self.start + offset) * scale, end=(self.end + offset) * scale,
                       center=(self.center + offset) * scale, radius=self.radius * scale)

    def bbox(self) -> np.ndarray:
        # The true extent: the end points plus every axis extreme the arc sweeps past.
        pts = [self.start, self.end]
        a0 = math.atan2(self.start[1] - self.center[1], self.start[0] - self.center[0])
        lo, hi = (a0, a0 + self.sweep) if self.ccw else (a0 - self.sweep, a0)
        k = math.ceil(lo / (math.pi / 2))
        while k * math.pi / 2 < hi:
            pts.append(self.center + self.radius * np.array([math.cos(k * math.pi / 2),
                                                             math.sin(k * math.pi / 2)]))
            k += 1
        pts = np.array(pts)
        return np.array([pts.min(0), pts.max(0)])

    def signed_area_term(self) -> float:
        # Chord term plus the circular segment between chord and arc (positive when ccw).
        chord = 0.5 * float(self.start[0] * self.end[1] - self.end[0] * self.start[1])
        segment = 0.5 * self.radius ** 2 * (self.sweep - math.sin(self.sweep))
        return chord + (segment if self.ccw else -segment)

    def start_direction(self) -> np.ndarray:
        return self.mid - self.start

    def end_direction(self) -> np.ndarray:
        return self.end - self.mid

    @classmethod
    def from_ends(cls, start: np.ndarray, end: np.ndarray, sweep: float, ccw: bool) -> "Arc":
        """The arc from ``start`` to ``end`` sweeping ``sweep`` radians in the given sense."""
        start = np.asarray(start, dtype=np.float64)
        end = np.asarray(end, dtype=np.float64)
        chord = end - start
        length = float(np.hypot(*chord))
        mid = (start + end) / 2
        if length == 0.0 or not 0.0 < sweep < 2 * math.pi:
            # A degenerate arc; keep the data, the solid builder reports it.
            return cls(start, end, mid, length / 2, sweep, ccw)
        radius = length / (2 * math.sin(sweep / 2))
        left = np.array([-chord[1], chord[0]]) / length
        offset = (length / 2) / math.tan(sweep / 2)
        center = mid + left * offset if ccw else mid - left * offset
        return cls(start, end, center, abs(radius), sweep, ccw)


@dataclass
class Circle:
    center: np.ndarray
    radius: float

    @property
    def start(self) -> np.ndarray:
        # A circle is a loop of its own; its "start" is its left-most point.
        return self.center - np.array([self.radius, 0.0])

    @property
    def end(self) -> np.ndarray:
        return self.start

    def reversed(self) -> "Circle":
        return self

    def transformed(self, offset: np.ndarray, scale: float) -> "Circle":
        return Circle((self.center + offset) * scale, self.radius * scale)

    def bbox(self) -> np.ndarray:
        return np.array([self.center - self.radius, self.center + self.radius])

    def signed_area_term(self) -> float:
        return math.pi * self.radius ** 2


Curve = Union[Line, Arc, Circle]


@dataclass
class Loop:
    curves: list[Curve]

    @property
    def start(self) -> np.ndarray:
        return self.curves[0].start

    def bbox(self) -> np.ndarray:
        boxes = np.array([c.bbox() for c in self.curves])
        return np.array([boxes[:, 0].min(0), boxes[:, 1].max(0)])

    def signed_area(self) -> float:
        return float(sum(c.signed_area_term() for c in self.curves))

    def transformed(self, offset: np.ndarray, scale: float) -> "Loop":
        return Loop([c.transformed(offset, scale) for c in self.curves])

    def reversed(self) -> "Loop":
        """The same loop traversed the other way, starting at the same point."""
        curves = [c.reversed() for c in reversed(self.curves)]
        return Loop(curves)


@dataclass
class Profile:
    """A closed region: its loops, the first one by the canonical order first."""

    loops: list[Loop] = field(default_factory=list)

    @property
    def start(self) -> np.ndarray:
        return self.loops[0].start

    def bbox(self) -> np.ndarray:
        boxes = np.array([lp.bbox() for lp in self.loops])
        return np.array([boxes[:, 0].min(0), boxes[:, 1].max(0)])

    def bbox_size(self) -> float:
        """The largest distance of the bounding box from the start point (Chebyshev)."""
        box = self.bbox()
        return float(np.max(np.abs(np.concatenate([box[1] - self.start, box[0] - self.start]))))

    def transformed(self, offset: np.ndarray, scale: float) -> "Profile":
        return Profile([lp.transformed(offset, scale) for lp in self.loops])

    def outer_index(self) -> int:
        """The loop that bounds the region: the one of largest enclosed area."""
        return int(np.argmax([abs(lp.signed_area()) for lp in self.loops]))


# --- canonical order -----------------------------------------------------------------

def _same(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return bool(np.all(np.abs(a - b) <= tol))


def chain_loop(curves: list[Curve]) -> list[Curve]:
    """Order and orient the curves of a closed loop so each starts where the last ended.

    The JSON lists a loop's curves in order but not always each one in the direction of
    travel; out-of-order curves are chained too. Raises CADFormatError if the curves do not
    form one closed chain.
    """
    if len(curves) == 1:
        return list(curves)
    if any(isinstance(c, Circle) for c in curves):
        raise CADFormatError("a circle shares a loop with other curves")
    scale = max(float(np.max(np.abs(np.array([c.start for c in curves] + [c.end for c in curves])))), 1e-12)
    tol = CHAIN_ATOL + CHAIN_RTOL * scale
    remaining = list(curves[1:])
    first = curves[0]
    # Orient the first curve so that it leads into the second (as listed).
    nxt = curves[1]
    if _same(first.start, nxt.start, tol) or _same(first.start, nxt.end, tol):
        if not (_same(first.end, nxt.start, tol) or _same(first.end, nxt.end, tol)):
            first = first.reversed()
    chain = [first]
    while remaining:
        tail = chain[-1].end
        for i, c in enumerate(remaining):          # the listed order first, then any
            if _same(c.start, tail, tol):
                chain.append(remaining.pop(i))
                break
            if _same(c.end, tail, tol):
                chain.append(remaining.pop(i).reversed())
                break
        else:
            raise CADFormatError("loop is not a connected chain of curves")
    if not _same(chain[-1].end, chain[0].start, tol):
        raise CADFormatError("loop is not closed")
    return chain


def _key(p: np.ndarray) -> tuple[float, float]:
    return (round(float(p[0]), 6), round(float(p[1]), 6))


def canonical_loop(curves: list[Curve]) -> Loop:
    """Chain, then start at the bottom-left-most curve start, then counter-clockwise."""
    chain = chain_loop(curves)
    if len(chain) == 1:
        return Loop(chain)
    start = min(range(len(chain)), key=lambda i: _key(chain[i].start))
    loop = Loop(chain[start:] + chain[:start])
    if loop.signed_area() < 0:
        loop = loop.reversed()
    return loop


def canonical_profile(loops: list[Loop]) -> Profile:
    """Sort loops by the bottom-left corner (x, then y) of their bounding boxes."""
    order = sorted(range(len(loops)), key=lambda i: _key(loops[i].bbox()[0]))
    return Profile([loops[i] for i in order])
