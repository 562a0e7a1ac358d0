"""The release's result layout: one h5 file per model with ``out_vec`` and ``gt_vec``.

Written by ``task=reconstruct``, read by the evaluation tasks. Files are flat:
``out/XXXX_ID.h5`` for the id ``XXXX/ID`` ("/" replaced by "_"), each with

- ``out_vec``: the decoded prediction, (N, 17) int64, unpadded: up to and including its first
  EOS row (the whole prediction, so its solid is the one the model made);
- ``gt_vec``: the input, (N, 17) int64, unpadded, ending in its EOS row;
- attribute ``id``: the model's id as the split spells it.

The release wrote its vectors cut before the ground truth's EOS; :func:`read_prediction`
reads both (its files are named ``ID_vec.h5``).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..cad import CADFormatError, macro as M
from ..cad.atomic import atomic_path

@dataclass
class Prediction:
    """One model's result file: ``out_vec`` and ``gt_vec`` (N, 17) int64, unpadded."""

    id: str
    out_vec: np.ndarray
    gt_vec: np.ndarray
    path: Path


def prediction_filename(mid: str) -> str:
    """``"0001/00010001"`` -> ``"0001_00010001.h5"`` (flat: "/" becomes "_")."""
    return mid.replace("/", "_") + ".h5"


def id_from_filename(path: str | os.PathLike) -> str:
    """The id a result file stands for, from its name (when it carries no ``id`` attribute).

    ``0001_00010001.h5`` -> ``0001/00010001``; the release's ``00010001_vec.h5`` ->
    ``0001/00010001`` (its folder is the id's first four digits); anything else: the stem.
    """
    stem = Path(path).stem
    m = re.fullmatch(r"(\d{8})_vec", stem)
    if m:
        return f"{m.group(1)[:4]}/{m.group(1)}"
    if "_" in stem:
        head, tail = stem.split("_", 1)
        return f"{head}/{tail}"
    return stem


def cut_at_eos(vec: np.ndarray) -> np.ndarray:
    """``vec`` up to and including its first EOS row (all of it if it has none)."""
    vec = np.asarray(vec)
    eos = np.flatnonzero(vec[:, 0] == M.EOS_IDX) if vec.ndim == 2 and len(vec) else []
    return vec[: eos[0] + 1] if len(eos) else vec


def write_prediction(folder: str | os.PathLike, mid: str, out_vec: np.ndarray,
                     gt_vec: np.ndarray) -> Path:
    """Write ``folder/<id>.h5``: ``out_vec``, ``gt_vec`` (cut after their EOS), atomically."""
    path = Path(folder) / prediction_filename(mid)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("out_vec", data=cut_at_eos(out_vec).astype(np.int64))
        f.create_dataset("gt_vec", data=cut_at_eos(gt_vec).astype(np.int64))
        f.attrs["id"] = mid
    return path


def read_prediction(path: str | os.PathLike, datasets: tuple[str, ...] = ("out_vec", "gt_vec")
                    ) -> Prediction:
    """One result file. ``gt_vec`` may be absent (a generated shape: pass ``("out_vec",)``;
    ``vec`` is accepted for ``out_vec``). Raises CADFormatError naming the file."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            mid = f.attrs.get("id")
            arrays = {}
            for name in datasets:
                key = name if name in f else ("vec" if name == "out_vec" and "vec" in f else None)
                if key is None:
                    raise KeyError(f"no dataset {name!r}")
                arrays[name] = np.asarray(f[key][()])
    except (OSError, KeyError) as e:
        raise CADFormatError(f"cannot read result file ({e})", str(path)) from e
    for name, vec in arrays.items():
        if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
            raise CADFormatError(f"{name} of shape {vec.shape}, expected (N, {M.N_COLS})",
                                 str(path))
    if isinstance(mid, bytes):
        mid = mid.decode()
    empty = np.zeros((0, M.N_COLS), np.int64)
    return Prediction(str(mid) if mid else id_from_filename(path),
                      arrays["out_vec"].astype(np.int64),
                      arrays.get("gt_vec", empty).astype(np.int64), path)


def prediction_files(folder: str | os.PathLike) -> list[Path]:
    """The result files of a folder (flat or nested), sorted, temp files left out."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"predictions folder {folder} does not exist")
    return sorted(p for p in folder.rglob("*.h5") if not p.name.startswith(".tmp-"))


def find_gt_json(root: str | os.PathLike | None, mid: str) -> Path | None:
    """The JSON file of ``mid`` ("XXXX/ID") under ``root``: ``root/XXXX/ID.json``, or
    ``root/ID.json`` (a flat folder, or a single ``XXXX`` folder), or None."""
    if root is None:
        return None
    root = Path(root)
    for candidate in (root / f"{mid}.json", root / f"{mid.split('/')[-1]}.json"):
        if candidate.is_file():
            return candidate
    return None


def load_predictions(folder: str | os.PathLike) -> tuple[list[Prediction], list[tuple[str, str]]]:
    """All result files of ``folder``: (readable predictions, [(file, reason)] of the others)."""
    preds, bad = [], []
    for path in prediction_files(folder):
        try:
            preds.append(read_prediction(path))
        except CADFormatError as e:
            bad.append((str(path), e.reason))
    return preds, bad
