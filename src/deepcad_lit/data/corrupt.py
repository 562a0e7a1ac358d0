"""Scan-like corruptions of a training cloud: what a real scan does to a
part's surface that a cloud sampled uniformly from the solid does not -- uneven density, a
missing side, a hole, a small misalignment -- drawn anew for each training cloud, so the
encoder learns to read a part from a cloud like a scan. Pure numpy on (N, 6) clouds (points,
then unit outward normals, as the point cache holds them); every draw from the
``numpy.random.Generator`` it is given.

The corruptions (:class:`ScanCorruption`, the ``points`` options ``density``,
``missing_side``, ``hole``, ``misalign`` and their magnitudes; each fires on a cloud with its
own probability, independently):

- **uneven density** (:func:`density_keep_probability`): each point kept with a probability
  that a smooth random field sets, from 1 where the field is highest to
  ``1 / density_contrast`` where it is lowest (:data:`DENSITY_WAVES` random plane waves whose
  wavelength is about the part's size, :data:`DENSITY_FREQUENCY`), so the cloud has a dense
  region and a sparse one, as a scan of a part partly out of the scanner's best range;
- **a missing side** (:func:`facing_away`): a view direction uniform on the sphere, and every
  point whose normal lies within ``missing_side_angle`` degrees of the direction away from the
  viewer removed (90: every point that faces away at all, as a single-view scan misses the
  back);
- **a hole** (:func:`in_ball`): the points within a ball centred on a random point of the
  cloud removed, its radius ``hole_radius`` times the cloud's largest half-extent (a fraction
  of the part's size, so the same in either frame);
- **misalignment** (:func:`misalign_rotation`, :func:`misalign_shift_scale`): a rotation
  about a random axis by up to ``misalign_degrees`` about the cloud's box centre (points and
  normals), and an isotropic scale in [1 - ``misalign_scale``, 1 + ``misalign_scale``] and a
  shift uniform in [-``misalign_shift``, ``misalign_shift``] per axis (units of the frame,
  whose largest half-extent is 0.75).

The removals are fixed in size and random in place; the misalignment's magnitudes are
bounds, each draw uniform within them (as ``rotate`` and ``scale`` are).

The point count stays the clean cloud's: the removals act on the dense pool as cached
(``points.n``), together, and then :func:`refill` draws the target count (``subsample``, else
the cloud's own) from what is left, without replacement where enough is left, else all of it
topped up by repeated points (as ``task=pc2cad`` tops up a small scan). A removal that would
leave fewer than :data:`MIN_KEPT_SHARE` of the pool's points is not made (a cloud no scan of
the part would give).

Where each sits against the frame (:mod:`deepcad_lit.cad.frame`), in the order
:class:`~deepcad_lit.data.pointclouds.CloudPerturbation` applies them:

1. the removals, on the dense pool in the dataset frame, then the refill (in place of the
   plain subset);
2. the noise and the other augmentations of ``perturb_cloud``;
3. the misalignment's rotation, **before the frame**: ``task=pc2cad`` fits the box frame to a
   scan as read, so a slightly turned scan is framed by the box of the turned points --
   centred, its largest half-extent exactly 0.75. Turning the cloud before the frame gives
   the encoder exactly that; turning it after would give clouds whose box is off the frame's
   (a few per cent larger), which no scan framed by ``task=pc2cad`` is. The removals come
   before the frame for the same reason: a scan's frame is fitted to the part of it that was
   scanned, not to the whole part;
4. the frame (``points.frame``);
5. the misalignment's shift and scale, **after the frame**: before it the box frame would
   undo them exactly (it fixes the centre and the size), so they would do nothing. After it
   they stand for a frame that is not quite the part's -- a box widened by stray points or
   narrowed by what the scan missed -- which the framed clouds otherwise never show; the
   cloud is then within a few per cent of the frame (``points.frame: bbox`` still holds up to
   the jitter asked for). In the dataset frame the same shift and scale apply to the
   dataset-frame cloud.

Validation and test clouds are never corrupted (the DataModule gives the corruption to the
training split only). The draws come from a child of the cloud's generator
(:func:`child_generator`), so the clean draws of the same cloud -- its subset, its noise --
are the same numbers with the corruptions on or off, and a cloud that no corruption fires on
is bitwise the clean one.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

DENSITY_WAVES = 8               # plane waves in the density field
DENSITY_FREQUENCY = 2.0         # their angular frequency, per half-extent of the cloud's box
MIN_KEPT_SHARE = 0.1            # a removal leaving fewer of the pool's points is not made


# --- draws ---------------------------------------------------------------------------------

def child_generator(rng: np.random.Generator) -> np.random.Generator:
    """A generator of its own derived from ``rng`` without drawing from it (its seed
    sequence's next child), so ``rng``'s stream is the same whether or not this one is
    made."""
    spawn = getattr(rng, "spawn", None)             # numpy >= 1.25
    if spawn is not None:
        return spawn(1)[0]
    return np.random.default_rng(rng.bit_generator._seed_seq.spawn(1)[0])


def random_direction(rng: np.random.Generator) -> np.ndarray:
    """A (3,) unit vector uniform on the sphere."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_rotation(rng: np.random.Generator, max_degrees: float) -> np.ndarray:
    """A (3, 3) rotation about a uniformly random axis by an angle uniform in
    [-max_degrees, max_degrees] (Rodrigues' formula)."""
    axis = random_direction(rng)
    angle = np.deg2rad(rng.uniform(-max_degrees, max_degrees))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def rotation_degrees(rot: np.ndarray) -> float:
    """The angle of a (3, 3) rotation, degrees in [0, 180]."""
    return float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0))))


def box_centre_half(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre (3,), largest half-extent) of the bounding box of (N, 3) points."""
    lo, hi = points.min(0), points.max(0)
    return (lo + hi) / 2, float((hi - lo).max()) / 2


# --- the removals: pure masks, and the draws that place them -------------------------------

@dataclass(frozen=True)
class DensityField:
    """``f(x) = sqrt(2 / K) * sum_k cos(omega_k . (x - centre) / half + phase_k)``: K plane
    waves in the coordinates of the cloud's box (centred, largest half-extent 1), so its
    wavelength is a share of the part's size whatever the frame."""

    omega: np.ndarray            # (K, 3)
    phase: np.ndarray            # (K,)

    @classmethod
    def draw(cls, rng: np.random.Generator, waves: int = DENSITY_WAVES,
             frequency: float = DENSITY_FREQUENCY) -> DensityField:
        return cls(rng.normal(0.0, frequency, size=(waves, 3)),
                   rng.uniform(0.0, 2 * np.pi, size=waves))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        centre, half = box_centre_half(points)
        x = (points - centre) / (half if half > 0 else 1.0)
        return np.sqrt(2.0 / len(self.phase)) * np.cos(x @ self.omega.T + self.phase).sum(1)


def density_keep_probability(points: np.ndarray, field: DensityField,
                             contrast: float) -> np.ndarray:
    """(N,) probability of keeping each of (N, 3) ``points``: ``contrast ** (-u)``, ``u`` the
    field rescaled to [0, 1] over the cloud from its highest to its lowest value -- 1 where the
    field is highest, ``1 / contrast`` where it is lowest (all 1 for a contrast of 1 or a flat
    field)."""
    f = field(points)
    span = float(f.max() - f.min())
    if not span > 0 or contrast <= 1:
        return np.ones(len(points))
    return np.power(float(contrast), -(f.max() - f) / span)


def facing_away(normals: np.ndarray, direction: np.ndarray, max_degrees: float) -> np.ndarray:
    """(N,) bool: the points whose unit normal lies within ``max_degrees`` of ``-direction``
    (the side a viewer in ``direction`` does not see; 90: every normal with a negative
    component along ``direction``)."""
    cos_away = normals @ -np.asarray(direction, np.float64)
    return cos_away > np.cos(np.deg2rad(max_degrees))


def in_ball(points: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: the points strictly within ``radius`` of ``centre``."""
    return np.einsum("ij,ij->i", points - centre, points - centre) < radius * radius


def thin_by_density(cloud: np.ndarray, rng: np.random.Generator, contrast: float) -> np.ndarray:
    """(N,) bool, the points kept: a :class:`DensityField` drawn, then each point kept with its
    :func:`density_keep_probability`."""
    field = DensityField.draw(rng)
    return rng.random(len(cloud)) < density_keep_probability(cloud[:, :3], field, contrast)


def drop_side(cloud: np.ndarray, rng: np.random.Generator, max_degrees: float) -> np.ndarray:
    """(N,) bool, the points kept: a view direction drawn (:func:`random_direction`, the
    first draw), the points :func:`facing_away` from it removed."""
    return ~facing_away(cloud[:, 3:6], random_direction(rng), max_degrees)


def drop_ball(cloud: np.ndarray, rng: np.random.Generator, radius: float) -> np.ndarray:
    """(N,) bool, the points kept: a ball centred on a point of the cloud drawn uniformly (the
    first draw, ``rng.integers(N)``), of ``radius`` times the cloud's largest half-extent,
    and the points :func:`in_ball` removed."""
    pts = cloud[:, :3]
    centre = pts[int(rng.integers(len(pts)))]
    return ~in_ball(pts, centre, radius * box_centre_half(pts)[1])


def refill(cloud: np.ndarray, keep: np.ndarray, n: int, rng: np.random.Generator
           ) -> np.ndarray:
    """``n`` rows of ``cloud`` drawn from those ``keep`` marks: without replacement in their
    stored order where there are more than ``n`` (the draw of ``subsample_cloud``: with every
    row kept it is the same subset), all of them where there are ``n``, else all of them then
    repeats drawn with replacement."""
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        raise ValueError("no points left to refill a cloud from")
    if len(idx) > n:
        return cloud[idx[np.sort(rng.choice(len(idx), size=int(n), replace=False))]]
    if len(idx) == n:
        return cloud[idx]
    return cloud[np.concatenate([idx, rng.choice(idx, size=int(n) - len(idx), replace=True)])]


# --- misalignment ----------------------------------------------------------------------------

def misalign_rotation(cloud: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """(N, 6) -> the same turned by ``rot`` about the centre of its points' box (normals
    turned too), float64."""
    cloud = np.asarray(cloud, np.float64)
    centre = box_centre_half(cloud[:, :3])[0]
    return np.concatenate([(cloud[:, :3] - centre) @ rot.T + centre, cloud[:, 3:6] @ rot.T], 1)


def misalign_shift_scale(cloud: np.ndarray, factor: float, shift: np.ndarray) -> np.ndarray:
    """(N, 6) -> points ``p * factor + shift`` (about the frame's origin), normals as they are
    (an isotropic scale and a translation do not turn them), float64."""
    cloud = np.asarray(cloud, np.float64)
    return np.concatenate([cloud[:, :3] * float(factor) + np.asarray(shift, np.float64),
                           cloud[:, 3:6]], 1)


# --- the options -------------------------------------------------------------------------------

@dataclass(frozen=True)
class ScanCorruption:
    """The scan-like corruptions of a training cloud (module doc): each a probability (0: off,
    the default) and its magnitude. Call its steps in the order of the module doc:
    :meth:`keep` (the removals; None where none fired), :meth:`turn` (before the frame),
    :meth:`jitter` (after the frame); one generator for the three (a child of the cloud's:
    :func:`child_generator`)."""

    density: float = 0.0
    density_contrast: float = 10.0
    missing_side: float = 0.0
    missing_side_angle: float = 90.0
    hole: float = 0.0
    hole_radius: float = 0.3
    misalign: float = 0.0
    misalign_degrees: float = 3.0
    misalign_shift: float = 0.02
    misalign_scale: float = 0.02

    def __post_init__(self):
        for name in ("density", "missing_side", "hole", "misalign"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"points.{name}={p}: a probability, expected 0 to 1")
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"points.{f.name}={getattr(self, f.name)}: expected >= 0")
        if self.density_contrast < 1:
            raise ValueError(f"points.density_contrast={self.density_contrast}: the ratio of "
                             "the densest to the sparsest region, expected >= 1")
        if self.missing_side_angle > 180:
            raise ValueError(f"points.missing_side_angle={self.missing_side_angle}: degrees, "
                             "expected 0 to 180")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """Its option names (the ``points`` keys)."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def defaults(cls) -> dict[str, float]:
        """{option: default} (all off)."""
        return {f.name: f.default for f in fields(cls)}

    @classmethod
    def from_options(cls, opts) -> ScanCorruption:
        """The corruption that a mapping of ``points`` options asks for (its keys of
        :meth:`keys`, the rest ignored; ValueError for a value out of range)."""
        return cls(**{key: float(opts[key]) for key in cls.keys() if key in opts})

    @property
    def removes(self) -> bool:
        return any((self.density, self.missing_side, self.hole))

    @property
    def active(self) -> bool:
        return self.removes or bool(self.misalign)

    def keep(self, cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        """(N,) bool, the points of ``cloud`` (N, 6) the removals leave, or None where none
        fired. Each removal of a nonzero probability draws its coin, then (if it fires) its
        place; one that would leave fewer than :data:`MIN_KEPT_SHARE` of the points is not
        made."""
        keep, fired = np.ones(len(cloud), bool), False
        floor = MIN_KEPT_SHARE * len(cloud)
        for p, remove, magnitude in ((self.density, thin_by_density, self.density_contrast),
                                     (self.missing_side, drop_side, self.missing_side_angle),
                                     (self.hole, drop_ball, self.hole_radius)):
            if p and rng.random() < p:
                kept = keep & remove(cloud, rng, magnitude)
                if kept.sum() >= max(floor, 1):
                    keep, fired = kept, True
        return keep if fired else None

    def turn(self, cloud: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
        """(cloud, whether the misalignment fired): its coin, then (if it fires) the
        rotation, applied (before the frame). The coin decides :meth:`jitter` too."""
        if not (self.misalign and rng.random() < self.misalign):
            return cloud, False
        if self.misalign_degrees:
            cloud = misalign_rotation(cloud, random_rotation(rng, self.misalign_degrees))
        return cloud, True

    def jitter(self, cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The misalignment's scale and shift (after the frame), for a cloud whose
        :meth:`turn` fired."""
        if not (self.misalign_scale or self.misalign_shift):
            return cloud
        factor = rng.uniform(1 - self.misalign_scale, 1 + self.misalign_scale)
        shift = rng.uniform(-self.misalign_shift, self.misalign_shift, size=3)
        return misalign_shift_scale(cloud, factor, shift)


__all__ = ["ScanCorruption", "DensityField", "density_keep_probability", "facing_away",
           "in_ball", "thin_by_density", "drop_side", "drop_ball", "refill",
           "misalign_rotation", "misalign_shift_scale", "random_rotation", "random_direction",
           "rotation_degrees", "child_generator", "box_centre_half", "DENSITY_WAVES",
           "DENSITY_FREQUENCY", "MIN_KEPT_SHARE"]
