"""The latent view of a CAD dataset: the frozen autoencoder's z of every model of a split.

The latent GAN trains on these instead of on sequences. They are a cache of the same
:class:`~deepcad_lit.data.datamodule.CADDataModule` (same store, same split, same ids), not a
second data path: ``task=encode`` computes them once per (autoencoder, split), into one h5 file
beside the autoencoder's checkpoint, and :class:`LatentDataModule` serves them after checking
that they belong to the DataModule's split and to the autoencoder the caller names.

The pool's latents (``task=train_lgan latents=pool|train+pool``): the same kind of file for the
first N models of the procedural pool the DataModule's training loop reads
(:meth:`~deepcad_lit.data.datamodule.CADDataModule.training_pool`: the stream's, or the mix's;
its validation and test vectors left out), ``<ckpt stem>.latents.pool<N>.h5``, its ``source``
the pool's identity (:func:`~deepcad_lit.data.stream.pool_identity`). :class:`LatentDataModule`
serves the split's latents, the pool's, or both one after the other.

File layout (:func:`write_latents`, atomic): ``ids`` (M,) UTF-8 strings, ``z`` (M, d_z)
float32, attributes ``ae_sha256`` (the autoencoder checkpoint's hash), ``split`` (a split's
name, or ``pool<N>``), ``representation``, ``source`` (empty for a split; the pool's identity).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, TensorDataset

from deepcad_lit.cad import CADFormatError
from deepcad_lit.cad.atomic import atomic_path

log = logging.getLogger(__name__)


@dataclass
class Latents:
    ids: list[str]
    z: np.ndarray                    # (M, d_z) float32
    ae_sha256: str
    split: str
    representation: str
    source: str = ""                 # a pool's identity (stream.pool_identity); "" for a split


def latents_path(ae_ckpt: str | os.PathLike, split: str = "train") -> Path:
    """Where ``task=encode`` keeps the latents of ``split`` (a split, or ``pool<N>``): beside
    the checkpoint, ``<ckpt stem>.latents.<split>.h5``."""
    ae_ckpt = Path(ae_ckpt)
    return ae_ckpt.with_name(f"{ae_ckpt.stem}.latents.{split}.h5")


def write_latents(path: str | os.PathLike, latents: Latents) -> Path:
    z = np.asarray(latents.z, dtype=np.float32)
    if z.ndim != 2 or len(z) != len(latents.ids):
        raise ValueError(f"{len(latents.ids)} ids and z of shape {z.shape}")
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("ids", data=np.array(latents.ids, dtype=object),
                         dtype=h5py.string_dtype("utf-8"))
        f.create_dataset("z", data=z)
        f.attrs.update(ae_sha256=latents.ae_sha256, split=latents.split,
                       representation=latents.representation, source=latents.source)
    return Path(path)


def read_latents(path: str | os.PathLike) -> Latents:
    try:
        with h5py.File(path, "r") as f:
            ids = [i.decode() if isinstance(i, bytes) else str(i) for i in f["ids"][()]]
            z = np.asarray(f["z"][()], dtype=np.float32)
            attrs = {k: str(f.attrs.get(k, "")) for k in ("ae_sha256", "split",
                                                          "representation", "source")}
    except FileNotFoundError:
        raise FileNotFoundError(f"latents {path} do not exist (task=encode ckpt=AE.ckpt)"
                                ) from None
    except (OSError, KeyError) as e:
        raise CADFormatError(f"not a latents file ({e})", str(path)) from e
    if z.ndim != 2 or len(z) != len(ids):
        raise CADFormatError(f"{len(ids)} ids and z of shape {z.shape}", str(path))
    if not np.all(np.isfinite(z)):
        raise CADFormatError("z holds nan or inf", str(path))
    return Latents(ids, z, **attrs)


class LatentDataModule(L.LightningDataModule):
    """Batches of latents (B, d_z) float32: those of one split of a CADDataModule, those of
    the first models of its training pool, or both.

    Args:
        data: the CADDataModule whose split (and pool) the latents encode.
        path: the split's latents file (:func:`write_latents`); None: no split's latents
            (``pool_path`` alone).
        ae_sha256: the autoencoder the caller decodes with; every file must match it.
        split: which split (``train``).
        batch_size: 256 (the supplement); ``drop_last`` so every critic step sees a full batch
            (the latents are reshuffled each epoch, so no model is left out for long).
        seed: the shuffling.
        pool_path: the latents of the first ``pool_n`` models of ``data``'s training pool
            (:meth:`~deepcad_lit.data.datamodule.CADDataModule.training_pool`, its
            validation and test vectors left out); None: none.
        pool_n: how many pool models ``pool_path`` holds.

    :attr:`latents` holds the split's latents, then the pool's (ids and z in that order);
    :attr:`counts` how many of each (``{"train": M, "pool": N}``).
    """

    def __init__(self, data, path: str | os.PathLike | None, ae_sha256: str | None = None,
                 split: str = "train", batch_size: int = 256, seed: int = 0,
                 pool_path: str | os.PathLike | None = None, pool_n: int | None = None):
        super().__init__()
        if path is None and pool_path is None:
            raise ValueError("LatentDataModule needs the latents of a split (path), of a pool "
                             "(pool_path), or both")
        self.data, self.ae_sha256 = data, ae_sha256
        self.path = Path(path) if path is not None else None
        self.pool_path = Path(pool_path) if pool_path is not None else None
        self.pool_n = None if pool_n is None else int(pool_n)
        self.split, self.batch_size, self.seed = split, batch_size, seed
        self.latents: Latents | None = None
        self.counts: dict[str, int] = {}

    def _read(self, path: Path, expected: list[str], what: str, rerun: str) -> Latents:
        """The latents of ``path``, which must be this autoencoder's of exactly ``expected``."""
        latents = read_latents(path)
        if self.ae_sha256 and latents.ae_sha256 != self.ae_sha256:
            raise ValueError(f"{path}: latents of another autoencoder "
                             f"({latents.ae_sha256[:12]}..., not {self.ae_sha256[:12]}...); "
                             f"rerun {rerun} with this checkpoint")
        if sorted(latents.ids) != sorted(expected):
            missing = len(set(expected) - set(latents.ids))
            extra = len(set(latents.ids) - set(expected))
            raise ValueError(f"{path}: its ids are not {what} ({missing} missing, {extra} "
                             f"extra); rerun {rerun} with this data")
        return latents

    def setup(self, stage: str | None = None) -> None:
        if self.latents is not None:
            return
        parts: dict[str, Latents] = {}
        if self.path is not None:
            self.data.setup("fit" if self.split in ("train", "validation") else "test")
            parts[self.split] = self._read(self.path, self.data.split_ids[self.split],
                                           f"the {self.split} split of {self.data.root}",
                                           "task=encode")
        if self.pool_path is not None:
            pool = self.data.training_pool(self.pool_n)
            if pool is None:
                raise ValueError(f"{self.pool_path}: latents of a pool, but {self.data.root} "
                                 "has no training pool (data.stream, data.mix)")
            parts["pool"] = self._read(
                self.pool_path, pool.ids,
                f"the first {len(pool.ids)} models of the pool {pool.store.path} (less its "
                "validation and test vectors)", "task=train_lgan latents=pool")
        first = next(iter(parts.values()))
        if len(parts) == 1:
            latents = first
        else:
            latents = Latents([i for part in parts.values() for i in part.ids],
                              np.concatenate([part.z for part in parts.values()]),
                              first.ae_sha256, "+".join(parts), first.representation,
                              parts["pool"].source)
        if len(latents.ids) < 2:
            raise ValueError(f"{self.path or self.pool_path}: {len(latents.ids)} latents; "
                             "need at least 2")
        self.counts = {name: len(part.ids) for name, part in parts.items()}
        self.latents = latents

    @property
    def d_z(self) -> int:
        self.setup()
        return int(self.latents.z.shape[1])

    def train_dataloader(self) -> DataLoader:
        self.setup()
        z = torch.from_numpy(self.latents.z)
        batch = min(self.batch_size, len(z))
        return DataLoader(TensorDataset(z), batch_size=batch, shuffle=True, drop_last=True,
                          generator=torch.Generator().manual_seed(self.seed))


__all__ = ["Latents", "LatentDataModule", "latents_path", "read_latents", "write_latents"]
