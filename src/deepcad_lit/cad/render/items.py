"""Pictures of models from vectors and files (STEP, DeepCAD JSON, vector files), one at a
time or many in the fault-isolated workers of :mod:`deepcad_lit.cad.workers`."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import CADFormatError
from .canvas import Color
from .solids import render_solid

RENDER_SUFFIXES = (".step", ".stp", ".h5", ".json")


def _vector_from_h5(path: str) -> np.ndarray:
    from ..h5io import read_vector_file
    return read_vector_file(path, ("vec", "out_vec"))


def _import_step(path: str):
    from build123d import import_step

    if not os.path.isfile(path):
        raise CADFormatError("no such file", path)
    try:
        shape = import_step(path)
    except Exception as e:
        raise CADFormatError(f"cannot read STEP ({type(e).__name__}: {e})", path) from e
    if shape is None or shape.is_null or not shape.faces():
        raise CADFormatError("not a STEP file with a shape in it", path)
    return shape


def render_item(item: Any, size: int = 256, fit: bool = True,
                color: Color = None) -> np.ndarray:
    """The (size, size, 3) uint8 picture of one model: an (N, 17) int vector (normalised
    units), or the path of a DeepCAD ``.json`` (normalised as
    :func:`deepcad_lit.cad.workers.build_and_sample` does: scaled by its normalisation
    factor, no centring), a ``.h5`` vector file (dataset ``vec``, or ``out_vec`` of a result
    file) or a ``.step``/``.stp`` file (arbitrary units). ``fit=True`` frames each model on
    its own bounding box (the whole shape, whatever its size and place); ``fit=False`` the
    normalised cube. Raises CADFormatError / InvalidSolidError naming the item."""
    from ..solid import build_solid

    if isinstance(item, (str, os.PathLike)):
        path = os.fspath(item)
        suffix = os.path.splitext(path)[1].lower()
        if suffix in (".step", ".stp"):
            solid = _import_step(path)
            return render_solid(solid, size, fit=fit, color=color)
        if suffix == ".json":
            from ..json_io import load_json
            model: Any = load_json(path).normalize()
        elif suffix == ".h5":
            model = _vector_from_h5(path)
        else:
            raise CADFormatError(f"cannot render a {suffix or 'suffix-less'} file "
                                 f"(expected one of {', '.join(RENDER_SUFFIXES)})", path)
        solid = build_solid(model, path)
    else:
        solid = build_solid(np.asarray(item), None)
    return render_solid(solid, size, fit=fit, color=color)


def render_job(payload: Any, size: int, seed: int) -> np.ndarray:
    """:data:`deepcad_lit.cad.workers.CloudJob` that renders: ``(size * size, 3)`` uint8 pixel
    rows of :func:`render_item`'s picture (the pool passes ``n_points`` as ``size``; ``seed``
    is unused: pictures are deterministic). The pool wants (n, 3) arrays, hence the rows;
    :func:`image_from_rows` turns a result back into an image::

        results = sample_clouds(items, n_points=256, job=render_job, cache_dir=None)
        images = [image_from_rows(r.points) if r.valid else r.reason for r in results]

    (Pictures are not cached: :class:`~deepcad_lit.cad.workers.CloudCache` checks for
    ``n_points`` rows, so pass ``cache_dir=None``.)
    """
    del seed
    return render_item(payload, int(size)).reshape(-1, 3)


def image_from_rows(rows: np.ndarray) -> np.ndarray:
    """(S*S, 3) pixel rows (what :func:`render_job` returns, as float32 from the pool) ->
    (S, S, 3) uint8 image."""
    rows = np.asarray(rows)
    s = int(round(math.sqrt(rows.shape[0])))
    if rows.ndim != 2 or rows.shape[1] != 3 or s * s != rows.shape[0]:
        raise ValueError(f"pixel rows of shape {rows.shape}: expected (S*S, 3)")
    return np.clip(np.rint(rows), 0, 255).astype(np.uint8).reshape(s, s, 3)


def render_many(items: Sequence[Any], size: int = 256, workers: int | None = None,
                timeout: float | None = 30.0, progress: bool = False,
                context: str = "forkserver", description: str = "rendering"
                ) -> list[tuple[np.ndarray | None, str | None]]:
    """Pictures of many models (items as :func:`render_item` takes them), each made in a
    fault-isolated worker of :mod:`deepcad_lit.cad.workers` (a model that hangs or crashes
    the kernel fails alone). Returns ``[(image (size, size, 3) uint8, None) or (None,
    reason)]`` in input order; never raises for one bad model. ``workers=0``: inline."""
    from ..workers import sample_clouds

    results = sample_clouds(list(items), n_points=int(size), seed=0, workers=workers,
                            timeout=timeout, cache_dir=None, progress=progress, job=render_job,
                            context=context, description=description)
    return [(image_from_rows(r.points), None) if r.valid else (None, r.reason or "failed")
            for r in results]
