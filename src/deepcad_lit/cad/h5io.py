"""Vector files in the release's layout: ``cad_vec/XXXX/ID.h5``, one int dataset ``vec``."""

from __future__ import annotations

import os

import h5py
import numpy as np

from . import macro as M
from .atomic import atomic_path
from .errors import CADFormatError


def read_vec(path: str | os.PathLike) -> np.ndarray:
    """The (N, 17) int64 vector stored in ``path`` (dataset ``vec``)."""
    path = os.fspath(path)
    try:
        with h5py.File(path, "r") as f:
            vec = np.asarray(f["vec"][()])
    except (OSError, KeyError) as e:
        raise CADFormatError(f"cannot read vector ({e})", path) from e
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})", path)
    return vec.astype(np.int64)


def write_vec(path: str | os.PathLike, vec: np.ndarray) -> None:
    """Write ``vec`` as dataset ``vec``, atomically: a killed write leaves no half file."""
    path = os.fspath(path)
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise ValueError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})")
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("vec", data=vec.astype(np.int64))
