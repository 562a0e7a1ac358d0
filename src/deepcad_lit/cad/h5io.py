"""Vector files in the release's layout: ``cad_vec/XXXX/ID.h5``, one int dataset ``vec``.

Every reader of a stored vector goes through :func:`vector_values`: a float dataset with a
NaN or an infinity in it (which a cast to int would turn into an arbitrary level) is a
CADFormatError naming the file, the dataset, the row and the column.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import h5py
import numpy as np

from . import macro as M
from .atomic import atomic_path
from .errors import CADFormatError

#: The datasets a vector file may hold its vector in, in the order they are looked for: a
#: decoded model's ``out_vec`` (task=generate's, the release's results), a data set's ``vec``.
VECTOR_DATASETS = ("out_vec", "vec")


def _column_name(col: int) -> str:
    return "command" if col == 0 else M.PARAM_NAMES[col - 1]


def vector_values(array: np.ndarray, source: str | None = None, dataset: str = "vec"
                  ) -> np.ndarray:
    """A stored (N, 17) vector as int64. Its values must be finite: a NaN or infinity
    (possible in a float dataset) is a CADFormatError naming ``source``, ``dataset``, the row
    (with its command) and the column, e.g. ``non-finite number NaN in vec row 3 (Ext),
    column e1``. The shape is checked too."""
    vec = np.asarray(array)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"{dataset} of shape {vec.shape}, expected (N, {M.N_COLS})",
                             source)
    if vec.dtype.kind not in "iub":
        try:
            values = vec.astype(np.float64)
        except (TypeError, ValueError) as e:
            raise CADFormatError(f"{dataset} of {vec.dtype} values, expected integers",
                                 source) from e
        bad = np.argwhere(~np.isfinite(values))
        if len(bad):
            row, col = (int(i) for i in bad[0])
            value = values[row, col]
            spelled = "NaN" if np.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
            cmd = values[row, 0]
            command = (f" ({M.COMMANDS[int(cmd)]})" if np.isfinite(cmd) and cmd == int(cmd)
                       and 0 <= cmd < M.N_COMMANDS else "")
            more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
            raise CADFormatError(f"non-finite number {spelled} in {dataset} row {row}"
                                 f"{command}, column {_column_name(col)}{more}", source)
    return vec.astype(np.int64)


def read_vector_file(path: str | os.PathLike, datasets: Sequence[str] = ("vec",)
                     ) -> np.ndarray:
    """The (N, 17) int64 vector of an h5 file: the first of ``datasets`` it holds
    (:func:`vector_values`). A CADFormatError naming the file where there is none."""
    path = os.fspath(path)
    try:
        with h5py.File(path, "r") as f:
            name = next((d for d in datasets if d in f), None)
            if name is None:
                raise CADFormatError(f"no dataset {' or '.join(datasets)} (has "
                                     f"{sorted(f.keys())})", path)
            vec = np.asarray(f[name][()])
    except OSError as e:
        raise CADFormatError(f"cannot read vector file ({e})", path) from e
    return vector_values(vec, path, name)


def read_vec(path: str | os.PathLike) -> np.ndarray:
    """The (N, 17) int64 vector stored in ``path`` (dataset ``vec``)."""
    return read_vector_file(path, ("vec",))


def write_vec(path: str | os.PathLike, vec: np.ndarray) -> None:
    """Write ``vec`` as dataset ``vec``, atomically: a killed write leaves no half file."""
    path = os.fspath(path)
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise ValueError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})")
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("vec", data=vec.astype(np.int64))
