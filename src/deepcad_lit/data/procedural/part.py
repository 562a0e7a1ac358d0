"""A part under construction: its extrusions (:class:`Feature`), the solids they add
(:class:`Prism`, with the faces later features may still use), its row budget, and the faces
and planes that the families of features (``base``, ``additive``, ``subtractive``) stand on."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.solid import extent_range

from .distributions import (LOG10_SIZE_MEAN, LOG10_SIZE_RANGE, LOG10_SIZE_STD, P_CHILD_HOLES,
                            P_TOP_CAP)
from .profiles import _region
from .sketch import Frame, Region, _Grid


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
        f = self.frame
        # the eight corners at once, each as Frame.world computes it
        u, v, h = (np.array(a, float)[:, None] for a in zip(*[
            (u, v, h) for u in box2[:, 0] for v in box2[:, 1] for h in (self.lo, self.hi)]))
        c = f.origin + u * f.x + v * f.y + h * f.n
        return np.array([c.min(0), c.max(0)])


class _Part:
    """A part under construction: its features, the prisms they add, its row budget."""

    # --- bookkeeping --------------------------------------------------------------------
    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.size = 10.0 ** float(np.clip(rng.normal(LOG10_SIZE_MEAN, LOG10_SIZE_STD), *LOG10_SIZE_RANGE))
        self.g = _Grid(self.size)
        self.features: list[Feature] = []
        self.prisms: list[Prism] = []
        self.rows = 1              # the EOS row
        self.pairs = 0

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
        boxes = np.array([p.world_box() for p in self.prisms])
        return np.array([boxes[:, 0].min(0), boxes[:, 1].max(0)])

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

    def pick_cap(self) -> tuple[Prism, str] | None:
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

    # --- planes across a prism ----------------------------------------------------------
    def mid_plane(self, p: Prism) -> tuple[Frame, np.ndarray, float, float] | None:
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

    def random_mid_plane(self, accept):
        """A random prism (free mid plane, safe region, ``accept(prism)``) with its mid plane
        (``mid_plane``'s tuple after the prism), or None."""
        cands = [p for p in self.prisms if "mid" in p.free and p.region.safe and accept(p)]
        if not cands:
            return None
        p = cands[int(self.rng.integers(len(cands)))]
        got = self.mid_plane(p)
        return None if got is None else (p, *got)
