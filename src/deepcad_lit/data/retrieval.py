"""The retrieval index of the fit-checked decode: a training split's latents and vectors, and
the nearest of them to a latent.

Point cloud to CAD's encoder predicts a latent z_hat; the training models whose latents (the
frozen autoencoder's z of their vectors) lie nearest to it are candidates in their own right:
their vectors are real, buildable models, and the input's fit chooses among them
(:mod:`deepcad_lit.lit.fit`). The index is built once per (autoencoder, training split) and
kept beside the point-cloud checkpoint (:func:`index_path`), so that ``task=pc2cad`` needs no
data set.

File layout (:func:`write_index`, atomic): ``ids`` (M,) UTF-8, ``z`` (M, d_z) float16 (the
nearest are ranked in float32 after the cast: the ranking of near-equal distances may differ
from float32 latents', which only reorders near-equal candidates), ``rows`` (R, 17) int16 the
vectors' rows up to and including each one's EOS, one after another, ``offsets`` (M + 1,)
int64 where each begins; attributes ``ae_sha256``, ``split``. 160k models of a few dozen rows
take about 80 MB (rows) + 80 MB (z) on disk; :meth:`RetrievalIndex.nearest` is one matrix
product per block of the index, a few ms per query at that size.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from deepcad_lit.cad import CADFormatError
from deepcad_lit.cad import macro as M
from deepcad_lit.cad.atomic import atomic_path

INDEX_NAME = "retrieval_index.h5"
#: Rows of the index ranked at once by :meth:`RetrievalIndex.nearest` (bounds its memory).
BLOCK = 1 << 16


def index_path(ckpt: str | os.PathLike) -> Path:
    """Where the index of a point-cloud checkpoint lives: ``retrieval_index.h5`` in the
    checkpoint's folder (``task=train_pc2cad`` writes it into ``checkpoints/``)."""
    return Path(ckpt).resolve().parent / INDEX_NAME


@dataclass
class RetrievalIndex:
    ids: list[str]
    z: np.ndarray                  # (M, d_z) float32 (float16 on disk)
    rows: np.ndarray               # (R, 17) int64: every vector's rows, EOS included
    offsets: np.ndarray            # (M + 1,) int64
    ae_sha256: str
    split: str = "train"

    @classmethod
    def of(cls, ids, z, vectors, ae_sha256: str, split: str = "train") -> RetrievalIndex:
        """From ids, latents (M, d_z) and release vectors (M, L, 17) (each cut after its
        first EOS)."""
        z = np.asarray(z, np.float32)
        vectors = [np.asarray(v) for v in vectors]
        if z.ndim != 2 or not len(ids) == len(z) == len(vectors):
            raise ValueError(f"{len(ids)} ids, z of shape {z.shape}, {len(vectors)} vectors")
        cut = []
        for v in vectors:
            eos = np.flatnonzero(v[:, 0] == M.EOS_IDX)
            cut.append(v[: eos[0] + 1] if len(eos) else np.concatenate([v, M.eos_row()[None]]))
        offsets = np.concatenate([[0], np.cumsum([len(v) for v in cut])]).astype(np.int64)
        rows = (np.concatenate(cut) if cut else np.zeros((0, M.N_COLS))).astype(np.int64)
        return cls(list(ids), z, rows, offsets, ae_sha256, split)

    def __len__(self) -> int:
        return len(self.ids)

    def vector(self, i: int) -> np.ndarray:
        """Model ``i``'s release vector, padded to 60 rows, int64."""
        return M.pad_vector(self.rows[self.offsets[i]:self.offsets[i + 1]])

    def nearest(self, z: np.ndarray, k: int, block: int = BLOCK) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` models whose latents are nearest (L2) to each of ``z`` (B, d_z): (indices
        (B, k) int64, squared distances (B, k) float32), nearest first; fewer than ``k``
        where the index holds fewer."""
        z = np.atleast_2d(np.asarray(z, np.float32))
        k = min(int(k), len(self))
        if k <= 0:
            return np.zeros((len(z), 0), np.int64), np.zeros((len(z), 0), np.float32)
        zz = (z * z).sum(1, keepdims=True)
        best_d = np.full((len(z), 0), np.inf, np.float32)
        best_i = np.zeros((len(z), 0), np.int64)
        for lo in range(0, len(self), block):
            part = self.z[lo:lo + block].astype(np.float32)
            d = zz - 2 * z @ part.T + (part * part).sum(1)[None]          # (B, block)
            kk = min(k, d.shape[1])
            pick = np.argpartition(d, kk - 1, axis=1)[:, :kk]
            best_d = np.concatenate([best_d, np.take_along_axis(d, pick, 1)], 1)
            best_i = np.concatenate([best_i, pick + lo], 1)
            order = np.argsort(best_d, axis=1, kind="stable")[:, :k]
            best_d, best_i = (np.take_along_axis(best_d, order, 1),
                              np.take_along_axis(best_i, order, 1))
        return best_i, np.maximum(best_d, 0)


def write_index(path: str | os.PathLike, index: RetrievalIndex) -> Path:
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("ids", data=np.array(index.ids, dtype=object),
                         dtype=h5py.string_dtype("utf-8"))
        f.create_dataset("z", data=index.z.astype(np.float16))
        f.create_dataset("rows", data=index.rows.astype(np.int16), compression="gzip")
        f.create_dataset("offsets", data=index.offsets)
        f.attrs.update(ae_sha256=index.ae_sha256, split=index.split)
    return Path(path)


def read_index(path: str | os.PathLike) -> RetrievalIndex:
    """The index at ``path``; CADFormatError naming the file where it is not one."""
    try:
        with h5py.File(path, "r") as f:
            ids = [i.decode() if isinstance(i, bytes) else str(i) for i in f["ids"][()]]
            z = np.asarray(f["z"][()], np.float32)
            rows = np.asarray(f["rows"][()], np.int64)
            offsets = np.asarray(f["offsets"][()], np.int64)
            attrs = {k: str(f.attrs.get(k, "")) for k in ("ae_sha256", "split")}
    except FileNotFoundError:
        raise FileNotFoundError(f"retrieval index {path} does not exist") from None
    except (OSError, KeyError) as e:
        raise CADFormatError(f"not a retrieval index ({e})", str(path)) from e
    if (z.ndim != 2 or len(z) != len(ids) or len(offsets) != len(ids) + 1
            or offsets[-1] != len(rows) or rows.ndim != 2 or rows.shape[1] != M.N_COLS):
        raise CADFormatError(f"inconsistent index: {len(ids)} ids, z {z.shape}, rows "
                             f"{rows.shape}, {len(offsets)} offsets", str(path))
    return RetrievalIndex(ids, z, rows, offsets, **attrs)


__all__ = ["RetrievalIndex", "index_path", "read_index", "write_index", "INDEX_NAME"]
