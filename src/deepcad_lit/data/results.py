"""The release's result layout (one h5 file per model with ``out_vec`` and ``gt_vec``), and
the two protocols that score it.

Written by ``task=reconstruct``, read by the evaluation tasks. Files are flat:
``out/XXXX_ID.h5`` for the id ``XXXX/ID`` ("/" replaced by "_"), each with

- ``out_vec``: the decoder's rows as it wrote them, (N, 17) int64: the raw argmax of every
  row (all 60, unused parameters -1), rows after its own first EOS included, so that either
  protocol can read it;
- ``gt_vec``: the input, (N, 17) int64, unpadded, ending in its EOS row;
- attributes ``id`` (the model's id as the split spells it), ``out_rows`` (``"raw"``: all
  the decoder's rows) and ``decode`` (``"argmax"``; the rules decode's ``"rules"``, EOS after
  its first EOS; or the validity-aware decode's ``"valid"`` with ``candidates``,
  ``candidate`` and ``protocol``).

The release wrote both vectors cut before the ground truth's EOS (its files are named
``ID_vec.h5``); :func:`read_prediction` reads those too. Files of an older
``task=reconstruct`` hold the prediction cut at its own EOS (``out_rows`` absent).

The protocols (format.md section 5, "What is scored"; :data:`PROTOCOLS`):

``release`` (the tables' protocol, the release's ``test.py`` and ``evaluation/``)
    ACC scores ``out_vec`` cut at the ground truth's length (its rows before its EOS), rows
    after the prediction's own EOS included; the solid is built from those same rows by the
    release's segment rules (:func:`deepcad_lit.cad.sequence.release_rows`: sketch rows
    after the last extrusion ignored, each profile stopped at its first EOS, a segment that
    does not start with SOL invalid).
``strict``
    The prediction up to and including its own first EOS, padded with EOS: ACC counts the
    rows after it as EOS, and the solid is built from it as it is (a dangling sketch, rows
    that do not form sketch-extrude pairs: invalid).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ..cad import CADFormatError, macro as M
from ..cad.atomic import atomic_path
from ..cad.h5io import vector_values
from ..cad.sequence import release_rows

#: The scoring protocols; the first is the tables' (the release's).
PROTOCOLS: tuple[str, ...] = ("release", "strict")
#: How tables and reports name them.
PROTOCOL_LABELS = {"release": "release protocol", "strict": "strict",
                   # not a protocol of result files: task=evaluate_pc2cad's figures of the
                   # solid task=pc2cad writes, placed on the input cloud's box
                   "placed": "placed on the input"}
#: ``out_rows`` of a file that holds all the decoder's rows.
RAW_ROWS = "raw"


def check_protocol(protocol: str) -> str:
    """``protocol`` itself if it is one of :data:`PROTOCOLS`, else ValueError."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol={protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    return protocol


@dataclass
class Prediction:
    """One model's result file: ``out_vec`` (the decoder's rows) and ``gt_vec`` (N, 17)
    int64; ``attrs``: the file's other attributes (``out_rows``, ``decode``, ...)."""

    id: str
    out_vec: np.ndarray
    gt_vec: np.ndarray
    path: Path
    attrs: dict = field(default_factory=dict)

    @property
    def decode(self) -> str:
        """How the prediction was decoded: ``argmax`` (also for files that do not say)."""
        return str(self.attrs.get("decode", "argmax"))

    @property
    def cut_at_own_eos(self) -> bool:
        """True for a file of an older ``task=reconstruct``: its prediction ends at its own
        EOS before the ground truth's length, so the rows the release protocol scores after
        it are unknown (counted as EOS)."""
        if self.attrs.get("out_rows") == RAW_ROWS or not len(self.out_vec):
            return False
        return (int(self.out_vec[-1, 0]) == M.EOS_IDX
                and len(self.out_vec) < gt_length(self.gt_vec))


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


def gt_length(gt_vec: np.ndarray) -> int:
    """The ground truth's rows before its first EOS (all of them if it has none)."""
    gt_vec = np.asarray(gt_vec)
    eos = np.flatnonzero(gt_vec[:, 0] == M.EOS_IDX) if gt_vec.ndim == 2 and len(gt_vec) else []
    return int(eos[0]) if len(eos) else len(gt_vec)


def scored_rows(out_vec: np.ndarray, gt_len: int | None, protocol: str = "release"
                ) -> np.ndarray:
    """The rows of a prediction that ``protocol`` scores by ACC (unpadded; the metrics pad
    them with EOS to the ground truth's length).

    ``release``: ``out_vec`` cut at ``gt_len`` rows (None: all), rows after its own EOS kept;
    ``strict``: ``out_vec`` up to and including its own first EOS."""
    out_vec = np.asarray(out_vec)
    if check_protocol(protocol) == "release":
        return out_vec if gt_len is None else out_vec[:gt_len]
    return cut_at_eos(out_vec)


def solid_rows(out_vec: np.ndarray, gt_len: int | None, protocol: str = "release",
               name: str | None = None) -> np.ndarray:
    """The vector whose solid ``protocol`` scores: ``release``:
    :func:`~deepcad_lit.cad.sequence.release_rows` of the scored rows (CADFormatError, naming
    ``name``, where a segment does not start with SOL); ``strict``: the scored rows as they
    are (the solid builder rejects what does not form sketch-extrude pairs)."""
    rows = scored_rows(out_vec, gt_len, protocol)
    return release_rows(rows, name) if protocol == "release" else rows


def prediction_rows(pred: Prediction, protocol: str = "release") -> tuple[np.ndarray,
                                                                          np.ndarray | str]:
    """(scored rows, solid rows or the reason there is no solid) of one result file."""
    n = gt_length(pred.gt_vec) if len(pred.gt_vec) else None
    scored = scored_rows(pred.out_vec, n, protocol)
    try:
        return scored, solid_rows(pred.out_vec, n, protocol, str(pred.path))
    except CADFormatError as e:
        return scored, e.reason


def write_prediction(folder: str | os.PathLike, mid: str, out_vec: np.ndarray,
                     gt_vec: np.ndarray, attrs: dict | None = None) -> Path:
    """Write ``folder/<id>.h5`` atomically: ``out_vec`` as given (the decoder's raw rows),
    ``gt_vec`` cut after its EOS, the attributes ``id``, ``out_rows="raw"``, ``decode``
    (default ``argmax``) and ``attrs``."""
    path = Path(folder) / prediction_filename(mid)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("out_vec", data=np.asarray(out_vec).astype(np.int64))
        f.create_dataset("gt_vec", data=cut_at_eos(gt_vec).astype(np.int64))
        f.attrs["id"] = mid
        f.attrs["out_rows"] = RAW_ROWS
        f.attrs["decode"] = "argmax"
        for key, value in (attrs or {}).items():
            f.attrs[key] = value
    return path


def read_prediction(path: str | os.PathLike, datasets: tuple[str, ...] = ("out_vec", "gt_vec")
                    ) -> Prediction:
    """One result file. ``gt_vec`` may be absent (a generated shape: pass ``("out_vec",)``;
    ``vec`` is accepted for ``out_vec``). Raises CADFormatError naming the file."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else
                         v.item() if isinstance(v, np.generic) else v)
                     for k, v in f.attrs.items() if k != "id"}
            mid = f.attrs.get("id")
            arrays = {}
            for name in datasets:
                key = name if name in f else ("vec" if name == "out_vec" and "vec" in f else None)
                if key is None:
                    raise KeyError(f"no dataset {name!r}")
                arrays[name] = np.asarray(f[key][()])
    except (OSError, KeyError) as e:
        raise CADFormatError(f"cannot read result file ({e})", str(path)) from e
    # shape and values (a NaN or an infinity of a float dataset is named by row and column)
    arrays = {name: vector_values(vec, str(path), name) for name, vec in arrays.items()}
    if isinstance(mid, bytes):
        mid = mid.decode()
    empty = np.zeros((0, M.N_COLS), np.int64)
    return Prediction(str(mid) if mid else id_from_filename(path), arrays["out_vec"],
                      arrays.get("gt_vec", empty), path, attrs)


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
