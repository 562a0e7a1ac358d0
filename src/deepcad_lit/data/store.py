"""Vector stores: the release's ``cad_vec/`` tree, or one packed h5 file, behind one interface.

Both hold (N, 17) vectors under ids ``"XXXX/ID"`` (the spelling of
``train_val_test_split.json``):

- :class:`TreeStore`: ``ROOT/cad_vec/XXXX/ID.h5``, one int dataset ``vec`` each (the release's
  own download works as it is). Each ``get`` opens one file.
- :class:`PackedStore`: one file with ``vecs`` (M, 60, 17) int16 (EOS-padded), ``ids`` (M,)
  byte strings and ``lengths`` (M,) (rows before padding; if absent, up to and including the
  first EOS row), as :func:`deepcad_lit.data.convert.pack_tree` writes it. Read into memory
  and validated once (about 2 KiB a model: 360 MiB for the whole DeepCAD set; a bad vector
  makes the whole file a CADFormatError naming it and the id), so ``get`` is a slice.

``get(id)`` returns an (N, 17) int64 array, unpadded, checked by :func:`validate_vector`; a
missing or corrupt file, or a vector outside the format, is a :class:`CADFormatError` naming
the file. The Dataset above turns such an item into a skip, never a failed batch.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from deepcad_lit.cad import CADFormatError, macro as M, read_vec
from deepcad_lit.cad.h5io import vector_values
from deepcad_lit.cad.atomic import TMP_PREFIX

VEC_DIR = "cad_vec"              # the release's folder of vector files
PACKED_NAME = "vectors.h5"       # the packed store's usual name inside a data folder
# TMP_PREFIX: the temporary files of atomic writes (never ids)


def validate_vector(vec: np.ndarray, source: str) -> np.ndarray:
    """``vec`` as (N, 17) int64 if it is a vector of the format, else a CADFormatError.

    Checks: 2-D with 17 columns, 1..60 rows, command indices in 0..5, parameters in
    -1..255 (-1 = unused).
    """
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})", source)
    if not 0 < vec.shape[0] <= M.MAX_TOTAL_LEN:
        raise CADFormatError(f"vector of {vec.shape[0]} rows, expected 1..{M.MAX_TOTAL_LEN}",
                             source)
    vec = vec.astype(np.int64)
    cmd, args = vec[:, 0], vec[:, 1:]
    if cmd.min() < 0 or cmd.max() >= M.N_COMMANDS:
        raise CADFormatError(f"command index outside 0..{M.N_COMMANDS - 1}", source)
    if args.min() < M.PAD_VAL or args.max() >= M.ARGS_DIM:
        raise CADFormatError(f"parameter outside {M.PAD_VAL}..{M.ARGS_DIM - 1}", source)
    return vec


class VectorStore(abc.ABC):
    """Vectors by id. ``ids`` is sorted; ``get(id)`` -> (N, 17) int64 unpadded."""

    path: Path

    @property
    @abc.abstractmethod
    def ids(self) -> list[str]: ...

    @abc.abstractmethod
    def get(self, mid: str) -> np.ndarray: ...

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, mid: object) -> bool:
        return mid in self._id_set

    def __iter__(self) -> Iterator[str]:
        return iter(self.ids)

    @property
    def _id_set(self) -> frozenset[str]:
        if getattr(self, "_ids_frozen", None) is None:
            self._ids_frozen = frozenset(self.ids)
        return self._ids_frozen

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, {len(self)} vectors)"


class TreeStore(VectorStore):
    """``root/cad_vec/XXXX/ID.h5`` (``root`` may also be the ``cad_vec`` folder itself)."""

    def __init__(self, root: str | os.PathLike):
        root = Path(root)
        if (root / VEC_DIR).is_dir():
            root = root / VEC_DIR
        elif not (root.name == VEC_DIR and root.is_dir()):
            raise FileNotFoundError(f"no {VEC_DIR}/ folder in {root}")
        self.path = root
        self._ids: list[str] | None = None

    @property
    def ids(self) -> list[str]:
        # Scanned once, on first use: a directory listing, not one stat per id.
        if self._ids is None:
            ids = []
            with os.scandir(self.path) as folders:
                for folder in folders:
                    if not folder.is_dir():
                        continue
                    with os.scandir(folder.path) as files:
                        ids += [f"{folder.name}/{f.name[:-3]}" for f in files
                                if f.name.endswith(".h5") and not f.name.startswith(TMP_PREFIX)]
            self._ids = sorted(ids)
        return self._ids

    def file(self, mid: str) -> Path:
        return self.path / f"{mid}.h5"

    def get(self, mid: str) -> np.ndarray:
        path = self.file(mid)
        if not path.is_file():
            raise CADFormatError("no such vector file", str(path))
        return validate_vector(read_vec(path), str(path))



class PackedStore(VectorStore):
    """One h5 file of padded int16 vectors (module doc), read into memory on opening."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        source = str(self.path)
        try:
            with h5py.File(self.path, "r") as f:
                vecs = np.asarray(f["vecs"][()])
                ids = [b.decode("utf-8") for b in np.asarray(f["ids"][()]).reshape(-1)]
                lengths = np.asarray(f["lengths"][()]) if "lengths" in f else None
                self.attrs = {k: (v.decode() if isinstance(v, bytes) else v)
                              for k, v in f.attrs.items()}
        except (OSError, KeyError, UnicodeDecodeError) as e:
            raise CADFormatError(f"cannot read packed vectors ({e})", source) from e
        if vecs.ndim != 3 or vecs.shape[1:] != (M.MAX_TOTAL_LEN, M.N_COLS):
            raise CADFormatError(f"vecs of shape {vecs.shape}, expected "
                                 f"(M, {M.MAX_TOTAL_LEN}, {M.N_COLS})", source)
        if len(ids) != len(vecs):
            raise CADFormatError(f"{len(ids)} ids for {len(vecs)} vectors", source)
        if lengths is None:      # up to and including the first EOS (60 if none)
            is_eos = vecs[:, :, 0] == M.EOS_IDX
            lengths = np.where(is_eos.any(1), is_eos.argmax(1) + 1, M.MAX_TOTAL_LEN)
        if lengths.shape != (len(vecs),):
            raise CADFormatError(f"lengths of shape {lengths.shape} for {len(vecs)} vectors",
                                 source)
        self._ids = sorted(ids)
        self._index = {mid: i for i, mid in enumerate(ids)}
        if len(self._index) != len(ids):
            raise CADFormatError("repeated ids", source)
        self._vecs = vecs
        self._lengths = lengths.astype(np.int64)
        self._validate_all(source)

    def _validate_all(self, source: str) -> None:
        """:func:`validate_vector` for every vector at once (so ``get`` is only a slice)."""
        vecs, lengths = self._vecs, self._lengths
        if vecs.dtype.kind not in "iub":         # a float store: NaN / inf pass every compare
            bad = np.flatnonzero(~np.isfinite(vecs.astype(np.float64)).all(axis=(1, 2)))
            if len(bad):
                vector_values(vecs[bad[0]], self._where(bad[0]), "vecs")    # raises, naming it
        bad_len = np.flatnonzero((lengths < 1) | (lengths > M.MAX_TOTAL_LEN))
        if len(bad_len):
            raise CADFormatError(f"vector of {lengths[bad_len[0]]} rows, expected "
                                 f"1..{M.MAX_TOTAL_LEN}", self._where(bad_len[0]))
        inside = np.arange(M.MAX_TOTAL_LEN)[None, :] < lengths[:, None]     # (M, 60)
        cmd = np.where(inside, vecs[:, :, 0], 0)
        bad = np.flatnonzero(((cmd < 0) | (cmd >= M.N_COMMANDS)).any(1))
        if len(bad):
            raise CADFormatError(f"command index outside 0..{M.N_COMMANDS - 1}",
                                 self._where(bad[0]))
        args = np.where(inside[:, :, None], vecs[:, :, 1:], 0)
        bad = np.flatnonzero(((args < M.PAD_VAL) | (args >= M.ARGS_DIM)).any((1, 2)))
        if len(bad):
            raise CADFormatError(f"parameter outside {M.PAD_VAL}..{M.ARGS_DIM - 1}",
                                 self._where(bad[0]))

    def _where(self, i: int) -> str:
        mid = next(k for k, v in self._index.items() if v == i)
        return f"{self.path}[{mid}]"

    @property
    def ids(self) -> list[str]:
        return self._ids

    def __contains__(self, mid: object) -> bool:
        return mid in self._index

    def get(self, mid: str) -> np.ndarray:
        try:
            i = self._index[mid]
        except KeyError:
            raise CADFormatError(f"no vector for id {mid!r}", str(self.path)) from None
        return self._vecs[i, : self._lengths[i]].astype(np.int64)   # validated on opening


def open_store(path: str | os.PathLike) -> VectorStore:
    """A store over ``path``: a packed ``.h5`` file, or a folder with ``cad_vec/`` (or the
    ``cad_vec`` folder itself)."""
    path = Path(path)
    if path.is_file():
        return PackedStore(path)
    if path.is_dir():
        return TreeStore(path)
    raise FileNotFoundError(f"no vector store at {path} (neither a packed .h5 file nor a "
                            f"folder with {VEC_DIR}/)")


__all__ = ["VectorStore", "TreeStore", "PackedStore", "open_store", "validate_vector",
           "VEC_DIR", "PACKED_NAME"]
