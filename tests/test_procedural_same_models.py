"""The generator's faster helpers make the same models, bit for bit, as the code they
replaced: the clearance of a profile (point in polygon, distance to its boundary) for many
points at once, a frame's normal without ``np.cross``, a prism's eight corners at once, a
weighted pick without ``rng.choice``, a line's box and a level's quantisation without numpy's
reductions.

The scalar versions are kept here as the reference; a pool and a run of drawn documents are
made once with them patched in and once with the package's own, for the same seed, and
compared (the vectors' bytes and ids, the documents' JSON, the draws and their rejections)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math

import numpy as np
import pytest

from deepcad_lit.cad import sequence
from deepcad_lit.cad.curves import Circle, Line
from deepcad_lit.data import stream as S
from deepcad_lit.data.procedural import (base, model, model_rng, profiles, sample_model, sketch,
                                         subtractive)
from deepcad_lit.data.procedural.part import Prism
from deepcad_lit.data.procedural.sketch import Frame, _Clearance, _pick
from deepcad_lit.data.store import PackedStore


# --- the reference: the code as it was, one point at a time ---------------------------------

def _ref_sample_curve(c, n: int = 24) -> np.ndarray:
    t = np.arange(n) / n
    if isinstance(c, Line):
        return c.start + t[:, None] * (c.end - c.start)
    if isinstance(c, Circle):
        a = 2 * np.pi * t
        return c.center + c.radius * np.stack([np.cos(a), np.sin(a)], 1)
    a0 = math.atan2(c.start[1] - c.center[1], c.start[0] - c.center[0])
    a = a0 + (1 if c.ccw else -1) * c.sweep * t
    return c.center + c.radius * np.stack([np.cos(a), np.sin(a)], 1)


def _ref_loop_points(loop) -> np.ndarray:
    return np.concatenate([_ref_sample_curve(c) for c in loop])


def _ref_inside(p: np.ndarray, poly: np.ndarray) -> bool:
    x, y = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    cross = (y > p[1]) != (y2 > p[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x + (p[1] - y) * (x2 - x) / (y2 - y)
    return bool(np.count_nonzero(cross & (p[0] < xi)) % 2)


def _ref_seg_distance(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab)
                / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    d = a + t[:, None] * ab - p
    return float(np.sqrt(np.min(np.einsum("ij,ij->i", d, d))))


class _RefClearance:
    def __init__(self, outer, holes=()):
        self.curves = outer
        self.outer = _ref_loop_points(outer)
        self.holes = [_ref_loop_points(h) for h in holes]

    def __call__(self, p) -> float:
        if not _ref_inside(p, self.outer) or any(_ref_inside(p, h) for h in self.holes):
            return -1.0
        return min([_ref_seg_distance(p, self.outer)]
                   + [_ref_seg_distance(p, h) for h in self.holes])

    def outer_only(self):                     # as it was: the outer loop sampled again
        return _RefClearance(self.curves)

    def many(self, points) -> np.ndarray:
        return np.array([self(np.asarray(p, float)) for p in points])

    def best(self, points):
        best = max(points, key=self)           # the first of the most room
        return best, self(best)


def _ref_world_box(self: Prism) -> np.ndarray:
    box2 = self.region.bbox()
    corners = [self.frame.world(u, v, h) for u in box2[:, 0] for v in box2[:, 1]
               for h in (self.lo, self.hi)]
    c = np.stack(corners)
    return np.stack([c.min(0), c.max(0)])


def _ref_pick(rng: np.random.Generator, probs: dict) -> str:
    keys = list(probs)
    p = np.array([probs[k] for k in keys], float)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


def _ref_line_bbox(self: Line) -> np.ndarray:
    pts = np.stack([self.start, self.end])
    return np.stack([pts.min(0), pts.max(0)])


def _ref_q(u) -> np.ndarray:
    return np.clip(np.round(np.asarray(u) * sequence.N), 0, sequence.N - 1).astype(np.int64)


@pytest.fixture
def reference(monkeypatch):
    """The helpers as they were in place of the package's."""
    monkeypatch.setattr(sketch, "_Clearance", _RefClearance)
    monkeypatch.setattr(profiles, "_Clearance", _RefClearance)
    monkeypatch.setattr(Frame, "n", property(lambda self: np.cross(self.x, self.y)))
    monkeypatch.setattr(Prism, "world_box", _ref_world_box)
    for module in (sketch, base, model, profiles, subtractive):
        monkeypatch.setattr(module, "_pick", _ref_pick)
    monkeypatch.setattr(Line, "bbox", _ref_line_bbox)
    monkeypatch.setattr(sequence, "_q", _ref_q)


# --- the helpers against the reference ------------------------------------------------------

def _ring(rng, n, r, center=(0.0, 0.0)):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 0.5 / n, n)
    rad = r * rng.uniform(0.5, 1.0, n)
    return np.stack([center[0] + rad * np.cos(a), center[1] + rad * np.sin(a)], 1)


def test_clearance_of_many_points_is_the_scalar_one_bit_for_bit():
    from deepcad_lit.cad.curves import Line

    rng = np.random.default_rng(7)
    for _ in range(40):
        outer = _ring(rng, int(rng.integers(3, 12)), 10 ** rng.uniform(-3, 0))
        scale = float(np.max(np.abs(outer)))
        hole = _ring(rng, int(rng.integers(3, 7)), 0.2 * scale, rng.uniform(-0.2, 0.2, 2) * scale)
        loops = [[Line(p, q) for p, q in zip(pts, np.roll(pts, -1, axis=0))]
                 for pts in (outer, hole)]
        points = [rng.uniform(-1.2, 1.2, 2) * scale for _ in range(64)]
        points[0] = hole.mean(0)                  # in the hole: no material
        for holes in ([], loops[1:]):
            new, ref = _Clearance(loops[0], holes), _RefClearance(loops[0], holes)
            got, want = new.many(points), ref.many(points)
            assert got.tobytes() == want.tobytes()
            assert (got < 0).any() and (got > 0).any()        # both kinds of point were met
            assert new(points[3]) == ref(points[3])
            best, room = new.best(points)
            ref_best, ref_room = ref.best(points)
            assert best is ref_best and room == ref_room


def test_pick_is_rng_choice():
    probs = {"a": 0.5, "b": 0.1, "c": 0.25, "d": 0.15, "e": 0.3}
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    got = [_pick(r1, probs) for _ in range(2000)]
    assert got == [_ref_pick(r2, probs) for _ in range(2000)] and len(set(got)) == 5
    assert r1.bit_generator.state == r2.bit_generator.state      # one draw each, as before


def test_line_box_and_levels_are_numpys():
    specials = [-0.0, 0.0, 1.0, -1.0, np.nan, np.inf]
    for a, b, c, d in itertools.product(specials, repeat=4):
        line = Line(np.array([a, b]), np.array([c, d]))
        assert line.bbox().tobytes() == _ref_line_bbox(line).tobytes()
    rng = np.random.default_rng(2)
    values = [*rng.uniform(-0.2, 1.2, 20000), *(np.arange(-40, 300) / 256), *(np.arange(
        -40, 600) / 512), -0.0, 1e300, -1e300, np.inf, -np.inf]
    for v in values:
        for u in (float(v), np.float64(v)):
            got, want = sequence._q(u), _ref_q(u)
            assert got == want and type(got) is type(want)
    arr = rng.uniform(0, 1, (5, 3))
    assert sequence._q(arr).tobytes() == _ref_q(arr).tobytes()


def test_frame_normal_is_np_cross():
    rng = np.random.default_rng(3)
    for _ in range(200):
        x, y = rng.normal(size=3), rng.normal(size=3)
        x[rng.integers(3)] = 0.0 if rng.random() < 0.5 else -0.0     # signed zeros too
        f = Frame(np.zeros(3), x, y)
        assert f.n.tobytes() == np.cross(x, y).tobytes()


# --- whole models: the same with the reference and with the package's helpers ---------------

def _docs_digest(n: int) -> str:
    h = hashlib.sha256()
    for i in range(n):
        h.update(json.dumps(sample_model(model_rng(0, i))).encode())
    return h.hexdigest()


def _pool_digest(folder) -> tuple[str, list[str], dict]:
    path = S.ensure_pool(folder, 640, seed=0, checked=False, workers=1, shard=512)
    store = PackedStore(path)
    h = hashlib.sha256()
    for mid in store.ids:
        h.update(mid.encode())
        h.update(np.ascontiguousarray(store.get(mid), dtype=np.int64).tobytes())
    report = json.loads((path.parent / S.REPORT_NAME).read_text())
    return h.hexdigest(), store.ids, {k: report[k] for k in ("draws", "rejections", "failures")}


@pytest.fixture(scope="module")
def made_by_the_package(tmp_path_factory):
    return _docs_digest(150), _pool_digest(tmp_path_factory.mktemp("pool_new"))


def test_drawn_documents_are_the_reference_ones(made_by_the_package, reference):
    assert _docs_digest(150) == made_by_the_package[0]


def test_pool_is_the_reference_one(made_by_the_package, reference, tmp_path):
    digest, ids, report = _pool_digest(tmp_path / "pool_ref")
    assert len(ids) == 640 and ids[0] == "stream0/00000000"
    assert (digest, ids, report) == made_by_the_package[1]
