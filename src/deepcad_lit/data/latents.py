"""The latent view of a CAD dataset: the frozen autoencoder's z of every model of a split.

The latent GAN trains on these instead of on sequences. They are a cache of the same
:class:`~deepcad_lit.data.datamodule.CADDataModule` (same store, same split, same ids), not a
second data path: ``task=encode`` computes them once per (autoencoder, split), into one h5 file
beside the autoencoder's checkpoint, and :class:`LatentDataModule` serves them after checking
that they belong to the DataModule's split and to the autoencoder the caller names.

File layout (:func:`write_latents`, atomic): ``ids`` (M,) UTF-8 strings, ``z`` (M, d_z)
float32, attributes ``ae_sha256`` (the autoencoder checkpoint's hash), ``split``,
``representation``.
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


def latents_path(ae_ckpt: str | os.PathLike, split: str = "train") -> Path:
    """Where ``task=encode`` keeps the latents of ``split``: beside the checkpoint,
    ``<ckpt stem>.latents.<split>.h5``."""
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
                       representation=latents.representation)
    return Path(path)


def read_latents(path: str | os.PathLike) -> Latents:
    try:
        with h5py.File(path, "r") as f:
            ids = [i.decode() if isinstance(i, bytes) else str(i) for i in f["ids"][()]]
            z = np.asarray(f["z"][()], dtype=np.float32)
            attrs = {k: str(f.attrs.get(k, "")) for k in ("ae_sha256", "split",
                                                          "representation")}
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
    """Batches of latents (B, d_z) float32 of one split of a CADDataModule.

    Args:
        data: the CADDataModule whose split the latents encode.
        path: the latents file (:func:`write_latents`).
        ae_sha256: the autoencoder the caller decodes with; the file must match it.
        split: which split (``train``).
        batch_size: 256 (the supplement); ``drop_last`` so every critic step sees a full batch
            (the split is reshuffled each epoch, so no model is left out for long).
        seed: the shuffling.
    """

    def __init__(self, data, path: str | os.PathLike, ae_sha256: str | None = None,
                 split: str = "train", batch_size: int = 256, seed: int = 0):
        super().__init__()
        self.data, self.path, self.ae_sha256 = data, Path(path), ae_sha256
        self.split, self.batch_size, self.seed = split, batch_size, seed
        self.latents: Latents | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.latents is not None:
            return
        latents = read_latents(self.path)
        if self.ae_sha256 and latents.ae_sha256 != self.ae_sha256:
            raise ValueError(f"{self.path}: latents of another autoencoder "
                             f"({latents.ae_sha256[:12]}..., not {self.ae_sha256[:12]}...); "
                             "rerun task=encode with this checkpoint")
        self.data.setup("fit" if self.split in ("train", "validation") else "test")
        expected = self.data.split_ids[self.split]
        if sorted(latents.ids) != sorted(expected):
            missing = len(set(expected) - set(latents.ids))
            extra = len(set(latents.ids) - set(expected))
            raise ValueError(f"{self.path}: its ids are not the {self.split} split of "
                             f"{self.data.root} ({missing} missing, {extra} extra); rerun "
                             "task=encode with this data")
        if len(latents.ids) < 2:
            raise ValueError(f"{self.path}: {len(latents.ids)} latents; need at least 2")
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
