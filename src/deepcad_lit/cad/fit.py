"""What a candidate CAD vector looks like from the input cloud's side: its solid, sampled, in
the box frame of :mod:`deepcad_lit.cad.frame` -- the worker job of the fit-checked decode
(:mod:`deepcad_lit.lit.fit`).

``task=pc2cad`` places a decoded solid on the input through the solid's own box
(:func:`~deepcad_lit.cad.frame.place_solid`: its box centred on the input's, with the input's
largest extent). In the input's box frame that placement is the solid's own box frame, so a
candidate's points in the input's frame are its surface samples mapped by
``BoxFrame.of_box(*solid_box(solid))`` -- the same box, the same map, with no input needed
here. The Chamfer distance of those points to the framed input cloud is the candidate's fit.

No torch (a worker job; :mod:`deepcad_lit.cad.workers` runs it in its fault-isolated pool).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .frame import BoxFrame, solid_box


def framed_samples(vec: Any, n_points: int = 2000, seed: int = 0,
                   protocol: str = "release") -> np.ndarray:
    """A :data:`~deepcad_lit.cad.workers.CloudJob`: ``vec`` a decoded vector (N, 17) (padding
    allowed), its rows read as ``task=pc2cad`` reads them by ``protocol``
    (:func:`~deepcad_lit.cad.sequence.generated_rows`), its solid built, ``n_points``
    surface points drawn with ``seed``, returned in the solid's own box frame (module doc),
    (n_points, 3) float32. Raises CADFormatError / InvalidSolidError where no solid is made."""
    from .points import sample_points
    from .sequence import generated_rows
    from .solid import build_solid

    solid = build_solid(generated_rows(np.asarray(vec), protocol))
    points = sample_points(solid, n_points, seed)
    return BoxFrame.of_box(*solid_box(solid)).to_frame(points).astype(np.float32)


def framed_samples_strict(vec: Any, n_points: int = 2000, seed: int = 0) -> np.ndarray:
    """:func:`framed_samples` with the rows as decoded (``protocol=strict``)."""
    return framed_samples(vec, n_points, seed, "strict")


def placed_samples(payload: Any, n_points: int = 2000, seed: int = 0) -> np.ndarray:
    """A :data:`~deepcad_lit.cad.workers.CloudJob`: the solid ``task=pc2cad`` writes for a
    vector and an input, sampled. ``payload``: ``vec`` (N, 17), ``center`` / ``scale`` (the
    input's :class:`~deepcad_lit.cad.frame.BoxFrame`), ``protocol``. Its rows read by
    ``protocol``, built, placed on the input's box
    (:func:`~deepcad_lit.cad.frame.place_solid`), ``n_points`` points drawn with ``seed``, in
    the input's own units, (n_points, 3) float32."""
    from .frame import place_solid
    from .points import sample_points
    from .sequence import generated_rows
    from .solid import build_solid

    solid = build_solid(generated_rows(np.asarray(payload["vec"]),
                                       payload.get("protocol", "release")))
    frame = BoxFrame(np.asarray(payload["center"], np.float64), float(payload["scale"]))
    return np.asarray(sample_points(place_solid(solid, frame), n_points, seed), np.float32)


#: The job of each protocol of ``task=pc2cad`` (picklable: top-level functions).
JOBS = {"release": framed_samples, "strict": framed_samples_strict}

__all__ = ["framed_samples", "framed_samples_strict", "placed_samples", "JOBS"]
