"""The base feature: the part's first extrusion, a new body on a standard (now and then a
turned or oblique) plane, its profile drawn from every family of profiles, extruded
one-sided, symmetric or two-sided."""

from __future__ import annotations

import math

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.curves import Circle

from .distributions import (BASE_EXTENT_PROBS, BASE_FRAME_PROBS, P_BASE_HOLES, P_FRAME_OBLIQUE,
                            P_FRAME_TURNED, P_NEGATIVE_BASE)
from .part import Feature, Prism, _Part, _span, _symmetric_e1
from .profiles import _region
from .sketch import Frame, _disk_region, _pick, _random_rotation, _standard_frame


def base(part: _Part) -> None:
    """Add the base feature to the empty ``part``."""
    rng, g = part.rng, part.g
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
        frame = frame.at(g(part.size * u(-0.6, 0.6), minimum=0))
    R = part.size * u(0.55, 1.0)
    region = None
    while region is None or any(len(lp) + 1 > M.MAX_N_CURVES for lp in region.loops):
        region = _region(rng, R, g, P_BASE_HOLES)
    # where the sketch sits in its plane: centred, a corner at the origin, or anywhere
    where = rng.random()
    box = region.bbox()
    if where < 0.3:
        region = region.moved(-box[0])
    elif where < 0.45:
        region = region.moved([g(part.size * u(-0.5, 0.5), 0), g(part.size * u(-0.5, 0.5), 0)])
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
    part.add(feat, Prism(frame, solid_region, lo, hi, free))
