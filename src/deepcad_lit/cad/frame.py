"""The frame the point-cloud encoder reads a cloud in, and how a decoded solid is placed back
on the cloud it came from: written down once, for the training clouds
(:mod:`deepcad_lit.data.pointclouds`), ``task=pc2cad``'s scans and the benchmarks.

The box frame (``bbox``): ``p -> (p - c) * s``, ``c`` the centre of the cloud's axis-aligned
bounding box and ``s`` the factor that makes its largest half-extent 0.75
(:data:`HALF_EXTENT`, the release's ``NORM_FACTOR``: a dataset model whose box is centred
measures that). It is fitted to the points the encoder is given -- a training cloud after its
subset and noise are drawn, a scan after it is read -- so a training cloud of a part and a
scan of the same part, at any position and scale, come out alike (up to sampling and
noise). The ``dataset`` frame is the DeepCAD normalised frame as the vectors are (each model
scaled about the origin so that its box fits [-0.75, 0.75]^3, not centred): the frame of the
clouds an encoder was trained on before this one existed (:data:`FRAMES`).

Decoded solids. The decoder makes a model in the dataset frame, whatever frame the encoder
read: z is the autoencoder's code of the dataset-frame vector. A model's dataset-frame box and
its box-frame box differ by a translation and a scale of its own (where its origin lies), which
a framed cloud does not show, so a solid is not mapped back by the inverse of the scan's
frame alone. :func:`place_solid` maps it through its own box instead: its own box frame takes
it into the box frame, the scan's frame takes it out, ``x -> (x - c_d) * s_d / s + c``, so
the placed solid's box is centred on the scan's with the same largest extent (its other
extents, and its shape, are the network's). Scale-free errors -- the proportions -- stay
errors; position and size come from the scan.

Pure geometry (numpy); :func:`place_solid` takes any build123d shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import macro as M

BBOX, DATASET = "bbox", "dataset"
FRAMES = (BBOX, DATASET)
HALF_EXTENT = M.NORM_FACTOR           # 0.75


def check_frame(frame: str, option: str = "frame") -> str:
    """``frame`` if it is one of :data:`FRAMES`, else a ValueError naming ``option``."""
    if frame not in FRAMES:
        raise ValueError(f"{option}={frame!r}: expected one of {', '.join(FRAMES)}")
    return frame


@dataclass(frozen=True)
class BoxFrame:
    """The map ``p -> (p - center) * scale`` into the box frame, and back (module doc)."""

    center: np.ndarray           # (3,)
    scale: float

    @classmethod
    def of_box(cls, lo, hi, extent: float = HALF_EXTENT) -> BoxFrame:
        """The frame of the box ``lo``..``hi`` (3 corners each): its centre to the origin,
        its largest half-extent to ``extent``. ValueError for a box of no extent."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        half = float((hi - lo).max()) / 2
        if not (np.isfinite(half) and half > 0):
            raise ValueError("a box with no extent")
        return cls((lo + hi) / 2, extent / half)

    @classmethod
    def fit(cls, points, extent: float = HALF_EXTENT) -> BoxFrame:
        """The frame of the bounding box of ``points`` (N, 3) (or (N, 6): the first three
        columns)."""
        pts = np.asarray(points, np.float64)[:, :3]
        return cls.of_box(pts.min(0), pts.max(0), extent)

    @classmethod
    def identity(cls) -> BoxFrame:
        return cls(np.zeros(3), 1.0)

    def to_frame(self, points) -> np.ndarray:
        """(N, 3) points in their own units -> in the frame, float64."""
        return (np.asarray(points, np.float64) - self.center) * self.scale

    def from_frame(self, points) -> np.ndarray:
        """(N, 3) points in the frame -> in the frame's source units, float64."""
        return np.asarray(points, np.float64) / self.scale + self.center

    def then_out_of(self, other: BoxFrame) -> tuple[float, np.ndarray]:
        """(factor k, offset t) of ``x -> other.from_frame(self.to_frame(x)) = k x + t``:
        into this frame, out of ``other``."""
        k = self.scale / other.scale
        return k, np.asarray(other.center, np.float64) - k * np.asarray(self.center)


def frame_cloud(cloud: np.ndarray, frame: str) -> np.ndarray:
    """A cloud (N, 3) or points + normals (N, 6) in the frame named ``frame``: ``bbox`` fits
    :class:`BoxFrame` to it and maps its points (the normals stay: the map is a translation
    and an isotropic scale); ``dataset`` leaves it as it is. Same dtype."""
    check_frame(frame)
    if frame == DATASET:
        return cloud
    out = np.array(cloud, copy=True)
    out[:, :3] = BoxFrame.fit(cloud).to_frame(cloud[:, :3])
    return out


def solid_box(solid) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of a build123d shape's bounding box."""
    box = solid.bounding_box()
    return (np.array([box.min.X, box.min.Y, box.min.Z]),
            np.array([box.max.X, box.max.Y, box.max.Z]))


def placement(solid, target: BoxFrame) -> tuple[float, tuple[float, float, float]]:
    """(factor, offset) that :func:`place_solid` moves ``solid`` by: ``x -> factor x +
    offset``."""
    k, t = BoxFrame.of_box(*solid_box(solid)).then_out_of(target)
    return float(k), tuple(float(x) for x in t)


def place_solid(solid, target: BoxFrame):
    """A decoded solid placed on the cloud whose frame is ``target``: through its own box
    frame, then out of ``target`` (module doc). Returns the moved copy."""
    k, t = placement(solid, target)
    return solid.scale(k).translate(t)


__all__ = ["BoxFrame", "frame_cloud", "place_solid", "placement", "solid_box", "check_frame",
           "FRAMES", "BBOX", "DATASET", "HALF_EXTENT"]
