"""The subtractive features: holes, pockets, grooves and hole patterns cut into a cap or a
flat side, cross holes through a prism, cuts through all of a prism's own plane, and the
intersection that trims a part. Each returns the feature and None (it adds no solid), or None
where the part offers no place for it."""

from __future__ import annotations

import math

import numpy as np

from deepcad_lit.cad import macro as M

from .distributions import P_BELOW_SAME_FRAME
from .part import Feature, _Part, _symmetric_e1
from .profiles import _region
from .sketch import Region, _disk_region, _pick


def _cut_regions(part: _Part, r: float, max_profiles: int, through: bool) -> list[Region] | None:
    """Profiles to cut inside a safe disk of radius ``r`` centred at the origin (an
    annular groove only when the cut is blind: cut through, it would free its core)."""
    rng, g = part.rng, part.g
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


def _depth(part: _Part, thickness: float, through_ok: bool = True) -> float:
    """A cut's depth into material ``thickness`` deep: through (to the far face or past
    it) when ``through_ok`` (nothing stands on the far face, which would be freed), or blind."""
    g, u = part.g, part.rng.uniform
    if part.rng.random() < 0.55 and through_ok:
        return g(thickness * (1.0 if part.rng.random() < 0.5 else u(1.05, 1.3)))
    return g(thickness * u(0.2, 0.8))


def cut_in_cap(part: _Part, max_profiles: int) -> tuple[Feature, None] | None:
    rng = part.rng
    got = part.pick_cap()
    if got is None:
        return None
    p, side = got
    frame, c, r = part.cap(p, side)
    d = _depth(part, p.thickness, through_ok=("lo" if side == "hi" else "hi") in p.free)
    regions = _cut_regions(part, r, max_profiles, through=d >= p.thickness)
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


def cut_in_side(part: _Part, max_profiles: int) -> tuple[Feature, None] | None:
    rng = part.rng
    cands = [(p, f) for p in part.prisms for f in ("+u", "-u", "+v", "-v") if f in p.free]
    if not cands:
        return None
    p, face = cands[int(rng.integers(len(cands)))]
    frame, c, r, depth = part.side(p, face)
    if r < 2 * part.g.step:
        return None
    opposite = {"+u": "-u", "-u": "+u", "+v": "-v", "-v": "+v"}[face]
    d = _depth(part, depth, through_ok=opposite in p.free)
    regions = _cut_regions(part, r, max_profiles, through=d >= depth)
    if not regions:
        return None
    frame2, shift = frame.rebased()
    regions = [rg.moved(c + shift) for rg in regions]
    p.free.discard(face)
    if d >= depth:
        p.free.discard(opposite)
    return Feature(frame2, regions, M.CUT, M.ONE_SIDED, -d), None


def cut_across(part: _Part, max_profiles: int) -> tuple[Feature, None] | None:
    """A cross hole through a prism, symmetric about the plane through its centre."""
    rng, g = part.rng, part.g
    got = part.random_mid_plane(lambda p: p.thickness >= 4 * g.step)
    if got is None:
        return None
    p, frame, c, half, sr = got
    rh = g(min(0.4 * p.thickness, 0.8 * sr) * rng.uniform(0.4, 1.0))
    if rh >= p.thickness / 2 or rh >= sr:
        return None
    region = _disk_region(np.zeros(2), rh)
    total = g(2 * half * rng.uniform(1.05, 1.3))
    frame, region = part.placed(region, frame, c)
    p.free.discard("mid")
    return Feature(frame, [region], M.CUT, M.SYMMETRIC, _symmetric_e1(total)), None


def cut_through_plane(part: _Part, max_profiles: int) -> tuple[Feature, None] | None:
    """Holes sketched in a prism's own plane, cut through all of it (both ways)."""
    rng, g = part.rng, part.g
    cands = [p for p in part.prisms if p.region.safe and {"hi", "lo"} <= p.free]
    if not cands:
        return None
    p = cands[int(rng.integers(len(cands)))]
    c, r = p.region.safe
    regions = _cut_regions(part, r, max_profiles, through=True)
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


def intersect_across(part: _Part) -> tuple[Feature, None] | None:
    """Trim the part with a cylinder or rounded bar across its base (the part's common
    part with it keeps the base's centre)."""
    rng, g = part.rng, part.g
    p = part.prisms[0]
    got = part.mid_plane(p)
    if got is None or p.thickness < 4 * g.step:
        return None
    frame, c, half, sr = got
    reach = max(p.thickness / 2, sr)
    R = g(reach * rng.uniform(0.8, 1.6))
    region = _disk_region(np.zeros(2), R)
    total = g(2 * half * rng.uniform(1.05, 1.3))
    frame, region = part.placed(region, frame, c)
    for q in part.prisms:
        q.free.clear()
    return Feature(frame, [region], M.INTERSECT, M.SYMMETRIC, _symmetric_e1(total)), None
