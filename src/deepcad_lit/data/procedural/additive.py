"""The additive features after the base: bosses on a cap or a flat side, ribs across a
prism, flanges in a prism's own plane. Each returns the feature and the solid it adds, or None
where the part offers no place for it."""

from __future__ import annotations

import math

import numpy as np

from deepcad_lit.cad import macro as M

from .distributions import P_BELOW_SAME_FRAME
from .part import Feature, Prism, _Part, _span, _symmetric_e1
from .sketch import _corner_loop, _disk_region, _finish_region


def boss_on_cap(part: _Part, op: int) -> tuple[Feature, Prism | None] | None:
    rng, g = part.rng, part.g
    got = part.pick_cap()
    if got is None:
        return None
    p, side = got
    frame, c, r = part.cap(p, side)
    if rng.random() < 0.3:        # concentric: a cylinder on a cylinder, a shaft on a plate
        rb = g(r / 0.9 * rng.uniform(0.3, 1.0))
        hole = g(rb * rng.uniform(0.3, 0.7)) if rng.random() < 0.15 else None
        region = _disk_region(np.zeros(2), rb, hole if hole and hole < rb else None)
        at, anchor = c, np.zeros(2)
    else:
        region = part.child_region(r * 10 ** rng.uniform(math.log10(0.3), math.log10(1.6)))
        if region is None:
            return None
        ang = rng.uniform(0, 2 * np.pi)
        at, anchor = c + rng.uniform(0, 0.5) * r * np.array([math.cos(ang), math.sin(ang)]), None
    h = g(max(p.thickness, part.size * 0.05) * 10 ** rng.uniform(math.log10(0.15), math.log10(1.5)))
    frame, region = part.placed(region, frame, at, anchor)
    feat = Feature(frame, [region], op, M.ONE_SIDED, h)
    prism = Prism(frame, region, 0.0, h, {"hi", "mid"} | ({"+u", "-u", "+v", "-v"} if region.rect else set()))
    p.free.discard(side)
    if side == "lo" and rng.random() < P_BELOW_SAME_FRAME:
        feat, prism = feat.flipped(), prism.flipped()
    return feat, prism


def boss_on_side(part: _Part, op: int) -> tuple[Feature, Prism | None] | None:
    rng, g = part.rng, part.g
    cands = [(p, f) for p in part.prisms for f in ("+u", "-u", "+v", "-v") if f in p.free]
    if not cands:
        return None
    p, face = cands[int(rng.integers(len(cands)))]
    frame, c, r, _ = part.side(p, face)
    if r < 2 * g.step:
        return None
    region = part.child_region(r * rng.uniform(0.4, 1.1), kinds={"circle": 0.4, "rect": 0.4, "slot": 0.1,
                                                                  "rounded_rect": 0.1})
    if region is None:
        return None
    h = g(part.size * 10 ** rng.uniform(math.log10(0.05), math.log10(0.6)))
    frame, region = part.placed(region, frame, c)
    p.free.discard(face)
    return (Feature(frame, [region], op, M.ONE_SIDED, h),
            Prism(frame, region, 0.0, h, {"hi"} | ({"+u", "-u", "+v", "-v"} if region.rect else set())))


def rib_across(part: _Part, op: int) -> tuple[Feature, Prism | None] | None:
    """A bar through a prism, sticking out on both sides (a symmetric extrusion)."""
    rng, g = part.rng, part.g
    got = part.random_mid_plane(lambda p: True)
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
    frame, region = part.placed(region, frame, c)
    p.free.discard("mid")
    lo, hi = _span(M.SYMMETRIC, _symmetric_e1(total), 0.0)
    return (Feature(frame, [region], op, M.SYMMETRIC, _symmetric_e1(total)),
            Prism(frame, region, lo, hi, {"hi", "lo"}))


def flange(part: _Part, op: int) -> tuple[Feature, Prism | None] | None:
    """A second profile in a prism's own sketch plane, extruded over a different span."""
    rng, g = part.rng, part.g
    cands = [p for p in part.prisms if p.region.safe and {"hi", "lo"} & p.free]
    if not cands:
        return None
    p = cands[int(rng.integers(len(cands)))]
    c, r = p.region.safe
    region = part.child_region(r * 10 ** rng.uniform(math.log10(0.6), math.log10(2.2)))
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
