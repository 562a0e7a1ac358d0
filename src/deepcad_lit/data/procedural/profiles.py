"""The families of profiles a feature is sketched with: plates, discs, rounded and
chamfered rectangles, slots, polygons, L/T/U sections, crosses, arches, D-shapes, sectors and
stars as outer loops; holes, corner holes and bolt circles as inner loops."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from deepcad_lit.cad import macro as M

from .distributions import SHAPE_PROBS
from .sketch import (Curve, Region, _arch_loop, _circle_loop, _Clearance, _corner_loop, _d_loop,
                     _Degenerate, _finish_region, _Grid, _map_loop, _pick, _rot2, _sector_loop,
                     _slot_loop)


@dataclass
class _Shape:
    outer: list[Curve]
    centers: list[np.ndarray]            # where a hole or a later feature naturally sits
    rect: tuple[float, float, float, float, float] | None = None
    hole_sites: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (centre, max r)
    ring: tuple[np.ndarray, float] | None = None   # a circular outer loop: (centre, radius)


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
        c, room = clear.best(shape.centers)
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
