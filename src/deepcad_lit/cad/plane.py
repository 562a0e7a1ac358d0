"""Sketch planes and their (theta, phi, gamma) angles (format.md section 3, step 4).

Two encodings of the same angles:

- ``faithful``: phi is the full azimuth ``atan2(n_y, n_x)``, so every plane decodes where
  Onshape put it.
- ``release``: the DeepCAD release's one-argument ``arctan(n_y / n_x)``; phi then spans only
  (-pi/2, pi/2), and a normal with a negative x component decodes with its x and y components
  negated. Kept to reproduce the 178k published vectors exactly.

One decoder (:func:`axes_from_angles`) serves both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Encoding = Literal["release", "faithful"]
ENCODINGS: tuple[str, ...] = ("release", "faithful")


def check_encoding(encoding: str) -> None:
    if encoding not in ENCODINGS:
        raise ValueError(f"unknown encoding {encoding!r}: expected one of {ENCODINGS}")


def _rounded(vec: np.ndarray) -> np.ndarray:
    # Both encodings round the axes to 6 decimals before taking angles, as the release does,
    # so that -0.0 and 1e-17 noise in the JSON do not decide a quadrant. (+0.0 turns -0.0 into 0.0.)
    return np.round(np.asarray(vec, dtype=np.float64), 6) + 0.0


def polar_angles(vec: np.ndarray, encoding: Encoding = "faithful") -> tuple[float, float]:
    """(theta, phi) of a 3D direction: theta = arccos(z / |v|), phi its azimuth."""
    v = _rounded(vec)
    norm = np.linalg.norm(v)
    theta = float(np.arccos(v[2] / norm))
    if encoding == "release":
        phi = float(np.arctan(v[1] / (v[0] + 1e-15)))
    else:
        phi = float(np.arctan2(v[1], v[0]))
    return theta, phi


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (``np.cross``'s own arithmetic, without its overhead)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def direction_from_polar(theta: float, phi: float) -> np.ndarray:
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def reference_x_axis(theta: float, phi: float) -> np.ndarray:
    """The world x axis rotated by R_z(phi) R_y(theta): the gamma = 0 direction of the plane."""
    # R_y(theta) [1, 0, 0] = (cos theta, 0, -sin theta); then R_z(phi).
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    return np.array([cp * ct, sp * ct, -st])


def plane_angles(normal: np.ndarray, x_axis: np.ndarray, encoding: Encoding = "faithful"
                 ) -> tuple[float, float, float]:
    """(theta, phi, gamma) of a sketch plane given its normal and x axis (world frame)."""
    check_encoding(encoding)
    normal = np.asarray(normal, dtype=np.float64)
    x_axis = np.asarray(x_axis, dtype=np.float64)
    theta, phi = polar_angles(normal, encoding)
    ref_x = reference_x_axis(theta, phi)
    cos_gamma = np.clip(np.round(np.dot(x_axis, ref_x), 6), -1.0, 1.0)
    gamma = float(np.arccos(cos_gamma))
    if np.dot(_cross(ref_x, x_axis), normal) < 0:
        gamma = -gamma
    return theta, phi, gamma


def axes_from_angles(theta: float, phi: float, gamma: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normal, x_axis, y_axis) of the plane with these angles: the one decoder."""
    normal = direction_from_polar(theta, phi)
    ref_x = reference_x_axis(theta, phi)
    ref_y = _cross(normal, ref_x)
    x_axis = ref_x * np.cos(gamma) + ref_y * np.sin(gamma)
    y_axis = _cross(normal, x_axis)
    return normal, x_axis, y_axis


@dataclass
class SketchPlane:
    """A right-handed frame in world space; profile curves live in its (x, y) coordinates."""

    origin: np.ndarray   # (3,)
    x_axis: np.ndarray   # (3,) unit
    y_axis: np.ndarray   # (3,) unit
    normal: np.ndarray   # (3,) unit, the extrusion direction of e1

    @classmethod
    def from_angles(cls, origin: np.ndarray, theta: float, phi: float, gamma: float) -> "SketchPlane":
        normal, x_axis, y_axis = axes_from_angles(theta, phi, gamma)
        return cls(np.asarray(origin, dtype=np.float64), x_axis, y_axis, normal)

    def angles(self, encoding: Encoding = "faithful") -> tuple[float, float, float]:
        return plane_angles(self.normal, self.x_axis, encoding)

    def encoded_axes(self, encoding: Encoding, angles: tuple[float, float, float] | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The (x, y) axes that the encoding itself uses to place a profile's start point.

        ``faithful`` uses the plane's own axes. The release takes x from its (theta, phi,
        gamma), so with the flawed phi, and y from its own polar round trip of the plane's y
        axis; both are reproduced here, since the published sketch positions carry them.
        ``angles``: this plane's ``angles(encoding)``, where the caller has them already.
        """
        check_encoding(encoding)
        if encoding == "faithful":
            return self.x_axis, self.y_axis
        _, x_axis, _ = axes_from_angles(*(angles or self.angles("release")))
        y_axis = direction_from_polar(*polar_angles(self.y_axis, "release"))
        return x_axis, y_axis

    def to_world(self, points_2d: np.ndarray) -> np.ndarray:
        """(..., 2) plane coordinates -> (..., 3) world points."""
        p = np.asarray(points_2d, dtype=np.float64)
        return self.origin + p[..., :1] * self.x_axis + p[..., 1:2] * self.y_axis

    def scaled(self, scale: float) -> "SketchPlane":
        return SketchPlane(self.origin * scale, self.x_axis, self.y_axis, self.normal)
