"""The files of one decoded model, made in a fault-isolated worker: its solid as STEP and STL,
its picture as PNG, its build123d script, and a point cloud on its surface.

:func:`export_model` has the :data:`~deepcad_lit.cad.workers.CloudJob` signature (bind the
options with ``functools.partial``), so ``sample_clouds(paths, job=partial(export_model,
...))`` builds many models in worker processes: a model the kernel rejects, hangs on or
crashes on costs only that model (its reason comes back), and every file is written
atomically beside the vector file, named by its stem. No torch here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import h5io
from .h5io import VECTOR_DATASETS

if TYPE_CHECKING:
    from .render import Framing

#: Datasets a vector file may hold its vector in, in order of preference.


def read_vector_file(path: str | os.PathLike) -> np.ndarray:
    """The (N, 17) int64 vector of an h5 file (dataset ``out_vec`` or ``vec``; finite values,
    :func:`deepcad_lit.cad.h5io.vector_values`)."""
    return h5io.read_vector_file(path, VECTOR_DATASETS)


def export_model(payload: str, n_points: int, seed: int, step: bool = True, stl: bool = True,
                 png: bool = True, size: int = 256, protocol: str | None = None,
                 code: bool = False) -> np.ndarray:
    """Build the solid of the vector file ``payload`` and write ``<stem>.step``,
    ``<stem>.stl``, ``<stem>.png`` and ``<stem>.py`` (the build123d script that rebuilds the
    solid, :mod:`deepcad_lit.cad.code`) beside it (as asked); return ``n_points`` points on
    its surface (normalised units). ``protocol``: None builds the file's vector as it is;
    ``"release"`` / ``"strict"`` read a generated vector by that protocol first
    (:func:`deepcad_lit.cad.sequence.generated_rows`). Raises CADFormatError /
    InvalidSolidError naming the file."""
    from .points import sample_points
    from .solid import construct, export_step, export_stl

    path = Path(payload)
    vec = read_vector_file(path)
    if protocol is not None:
        from .sequence import generated_rows
        vec = generated_rows(vec, protocol, str(path))
    solid, construction = construct(vec, str(path))
    if step:
        export_step(solid, path.with_suffix(".step"))
    if stl:
        export_stl(solid, path.with_suffix(".stl"))
    if png:                       # framed on the solid's own bounding box, framing stored
        from .render import render_solid_framed, save_png
        image, frame = render_solid_framed(solid, size=size)
        save_png(image, path.with_suffix(".png"), frame)
    if code:
        write_code(construction, path.with_suffix(".py"), source=path.name)
    return np.asarray(sample_points(solid, n_points, seed), dtype=np.float32)


def write_code(construction, path: str | os.PathLike, source: str | None = None,
               placement=None) -> bool:
    """Write the script of a :class:`~deepcad_lit.cad.solid.Construction` (normalised
    units; ``placement``: :class:`~deepcad_lit.cad.code.Placement`) at ``path``, atomically.
    A model whose script cannot be written keeps its other files: a warning, no script,
    False."""
    import warnings

    from .atomic import write_text
    from .code import UNITS_NORMALISED, construction_code

    path = Path(path)
    try:
        text = construction_code(construction, units=UNITS_NORMALISED, name=path.stem,
                                 source=source, placement=placement)
    except Exception as e:                  # the solid stands; only its script is missing
        warnings.warn(f"{path}: no script ({type(e).__name__}: {e})", RuntimeWarning,
                      stacklevel=2)
        return False
    write_text(path, text)
    return True


def framed_picture(vector_file: str | os.PathLike, reason: str | None = None
                   ) -> tuple[np.ndarray | str, "Framing | None"]:
    """(:func:`picture`, the :class:`~deepcad_lit.cad.render.Framing` stored in its PNG or
    None): what :func:`deepcad_lit.cad.render.pair_gallery` needs to show two pictures drawn
    apart at one scale."""
    png = Path(vector_file).with_suffix(".png")
    if reason is None and png.is_file():
        from .render import load_png
        return load_png(png)
    return reason or "no picture", None


def picture(vector_file: str | os.PathLike, reason: str | None = None) -> np.ndarray | str:
    """The PNG :func:`export_model` wrote beside ``vector_file``, as (H, W, 3) uint8; or, for a
    model that failed (``reason``) or has no picture, the reason itself, which the galleries of
    :mod:`deepcad_lit.cad.render` draw as a placeholder tile."""
    return framed_picture(vector_file, reason)[0]


__all__ = ["export_model", "write_code", "picture", "framed_picture", "read_vector_file",
           "VECTOR_DATASETS"]
