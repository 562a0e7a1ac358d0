"""The fixed orthographic camera and what a picture frames: :class:`Framing` (the square of
the screen plane it shows: the object's own, or the cube's) and its world -> pixel mapping."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

# Where the camera looks from (towards the origin): front-right, above; not the exact
# isometric (1, -1, 1), whose view lines up the edges of axis-aligned boxes.
VIEW_FROM = (1.0, -1.35, 1.2)
# World up (z), drawn upwards.
UP = (0.0, 0.0, 1.0)
# fit=False frames this cube of normalised units: the DeepCAD normalisation puts every model
# in [-0.75, 0.75]^3 (its largest |bounding-box corner| is 0.75); a reconstruction that
# strays beyond is cut at the picture's border (fit=True, the default, never cuts).
FRAME_CUBE = 0.75
# Empty border around the framed region, as a fraction of the half width: the cube's
# projection (fit=False), the object's own (fit=True).
MARGIN = 0.03
FIT_MARGIN = 0.1


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def camera_basis() -> np.ndarray:
    """(3, 3): rows ``right``, ``up``, ``forward`` (into the scene) of the fixed camera."""
    forward = -_unit(VIEW_FROM)
    right = _unit(np.cross(forward, UP))
    up = np.cross(right, forward)
    return np.stack([right, up, forward])


@dataclass(frozen=True)
class Framing:
    """What one picture shows: the square of the camera's screen plane centred on ``center``
    (screen x, y) with half width ``half``, in world units (normalised units for DeepCAD
    models). Two pictures of equal pixel size with equal ``half`` are drawn at one scale."""

    center: tuple[float, float]
    half: float

    @classmethod
    def fit(cls, points: np.ndarray, margin: float = FIT_MARGIN) -> "Framing":
        """The framing of the bounding box of ``points`` (N, 3) as the camera sees it, with
        ``margin`` (a fraction of the half width) of empty border; the cube's framing where
        there are no finite points."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not len(pts):
            return cls.cube()
        q = pts @ camera_basis()[:2].T
        lo, hi = q.min(axis=0), q.max(axis=0)
        half = max(float((hi - lo).max()) / 2.0, 1e-9)
        c = (lo + hi) / 2.0
        return cls((float(c[0]), float(c[1])), half * (1.0 + margin))

    @classmethod
    def cube(cls) -> "Framing":
        """The fixed framing of ``fit=False``: the cube [-FRAME_CUBE, FRAME_CUBE]^3."""
        # The projection of the cube [-c, c]^3 spans c * sum|row| along each screen axis.
        half = FRAME_CUBE * float(np.abs(camera_basis()[:2]).sum(axis=1).max())
        return cls((0.0, 0.0), half * (1.0 + MARGIN))

    def to_json(self) -> str:
        return json.dumps({"center": list(self.center), "half": self.half})

    @classmethod
    def from_json(cls, text: str) -> "Framing | None":
        """The framing :meth:`to_json` wrote; None for text that is not one."""
        try:
            d = json.loads(text)
            center, half = (float(d["center"][0]), float(d["center"][1])), float(d["half"])
        except (ValueError, TypeError, KeyError, IndexError):
            return None
        ok = half > 0 and all(math.isfinite(v) for v in (*center, half))
        return cls(center, half) if ok else None


class _Frame:
    """World -> pixel mapping of one picture: ``(x_px, y_px, depth)`` at ``n`` pixels wide."""

    def __init__(self, center: np.ndarray, half: float, n: int):
        self.basis = camera_basis()
        self.center = np.asarray(center, dtype=np.float64)   # (2,) screen-plane centre
        self.half = float(half)                              # world half width shown
        self.n = int(n)
        self.px_world = 2.0 * self.half / self.n             # world size of one pixel

    def project(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3): pixel x, pixel y (down), depth (world units)."""
        q = np.asarray(p, dtype=np.float64) @ self.basis.T
        s = self.n / (2.0 * self.half)
        x = (q[..., 0] - self.center[0]) * s + self.n / 2.0
        y = self.n / 2.0 - (q[..., 1] - self.center[1]) * s
        return np.stack([x, y, q[..., 2]], axis=-1)


def _framing(points: np.ndarray, fit: bool, frame: Framing | None) -> Framing:
    """``frame`` if given, else the points' own (``fit``) or the cube's framing."""
    if frame is not None:
        return frame
    return Framing.fit(points) if fit else Framing.cube()
