"""``task=encode``: the frozen autoencoder's z of every model of a split, cached beside it.

    python -m deepcad_lit task=encode ckpt=AE.ckpt [split=train] [data=...]

Writes ``<ckpt stem>.latents.<split>.h5`` next to the checkpoint (ids + z, the checkpoint's
hash; :mod:`deepcad_lit.data.latents`), computed once: a file that already holds this
checkpoint's latents of this split of this data is reused (``overwrite=true`` recomputes).
The same code encodes, for ``task=train_lgan latents=pool``, the first N models of the data's
training pool into ``<ckpt stem>.latents.pool<N>.h5`` (:func:`ensure_pool_latents`).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from deepcad_lit.cad.errors import UsageError
from deepcad_lit.data.latents import Latents, latents_path, read_latents, write_latents
from deepcad_lit.lit.frozen import AutoencoderRef, load_frozen_autoencoder
from deepcad_lit.progress import progress_bar

log = logging.getLogger(__name__)


def _check_representation(model, datamodule) -> None:
    if datamodule.representation.name != model.representation.name:
        raise ValueError(f"the autoencoder's representation {model.representation.name!r} is "
                         f"not the data's {datamodule.representation.name!r} "
                         "(data.representation=...)")


def encode_batches(model, loader, device: str = "cpu", progress: bool = True,
                   label: str = "encode") -> tuple[list[str], np.ndarray]:
    """(ids, z (M, d_z) float32) of every model ``loader``'s batches hold, in their order."""
    import torch

    ids, zs = [], []
    with progress_bar(label, len(loader), enabled=progress,
                      transient=True) as update, torch.no_grad():
        for batch in loader:
            if len(batch["command"]):
                zs.append(model.encode(batch["command"].to(device),
                                       batch["args"].to(device)).float().cpu().numpy())
                ids += list(batch["id"])
            update(advance=1)
    z = np.concatenate(zs) if zs else np.zeros((0, model.net.config["d_z"]), np.float32)
    return ids, z


def encode_split(model, datamodule, split: str = "train", device: str = "cpu",
                 progress: bool = True) -> tuple[list[str], np.ndarray]:
    """(ids, z (M, d_z) float32) of every model of ``split``, in the split's order."""
    _check_representation(model, datamodule)
    datamodule.setup("fit" if split in ("train", "validation") else "test")
    return encode_batches(model, datamodule.dataloader(split, shuffle=False), device, progress,
                          f"encode {split}")


def encode_pool(model, datamodule, n: int, device: str = "cpu",
                progress: bool = True) -> tuple[list[str], np.ndarray]:
    """(ids, z (M, d_z) float32) of the first ``n`` models of the data's training pool
    (:meth:`~deepcad_lit.data.datamodule.CADDataModule.training_pool`), in its order."""
    _check_representation(model, datamodule)
    return encode_batches(model, datamodule.training_pool_dataloader(n), device, progress,
                          f"encode pool {n}")


def _cached_or_encoded(ae_ckpt, ref: AutoencoderRef, path: Path, name: str,
                       expected: list[str], source: str, encode, device: str,
                       overwrite: bool, option: str, task: str | None) -> Path:
    """``path`` if it holds this checkpoint's latents of exactly ``expected`` (and
    ``source``), else ``encode(model)``'s written there (atomic)."""
    if path.is_file() and not overwrite:
        try:
            cached = read_latents(path)
            if (cached.ae_sha256 == ref.sha256 and sorted(cached.ids) == sorted(expected)
                    and cached.source == source):
                log.info("latents of %d %s models: %s (cached)", len(cached.ids), name, path)
                return path
            log.info("%s is stale (another checkpoint, split or pool); recomputing", path)
        except Exception as e:                       # a corrupt cache is recomputed
            log.warning("%s: %s; recomputing", path, e)
    model = load_frozen_autoencoder(ae_ckpt, device=device, option=option,
                                    task=task).to(device)
    t0 = time.perf_counter()
    ids, z = encode(model)
    write_latents(path, Latents(ids, z, ref.sha256, name, model.representation.name, source))
    log.info("encoded %d %s models in %.1fs -> %s", len(ids), name,
             time.perf_counter() - t0, path)
    return path


def _reference(ae_ckpt, option: str, task: str | None) -> AutoencoderRef:
    from deepcad_lit.lit.checkpoints import AUTOENCODERS, expect

    expect(ae_ckpt, AUTOENCODERS, option, task)
    return AutoencoderRef.of(ae_ckpt)


def ensure_latents(ae_ckpt: str | os.PathLike, datamodule, split: str = "train",
                   device: str = "cpu", overwrite: bool = False, progress: bool = True,
                   option: str = "ae_ckpt", task: str | None = None
                   ) -> tuple[Path, AutoencoderRef]:
    """The latents file of ``split`` for this checkpoint (of task=train, or the release's
    ``.pth``) and data, computed if missing or stale. Returns (path, the checkpoint's
    reference). A file that is no autoencoder: a CheckpointError naming ``option``."""
    ref = _reference(ae_ckpt, option, task)
    datamodule.prepare_data()
    datamodule.setup("fit" if split in ("train", "validation") else "test")
    path = _cached_or_encoded(
        ae_ckpt, ref, latents_path(ae_ckpt, split), split, datamodule.split_ids[split], "",
        lambda model: encode_split(model, datamodule, split, device, progress),
        device, overwrite, option, task)
    return path, ref


def ensure_pool_latents(ae_ckpt: str | os.PathLike, datamodule, n: int, device: str = "cpu",
                        overwrite: bool = False, progress: bool = True,
                        option: str = "ae_ckpt", task: str | None = None,
                        n_option: str = "latents_pool") -> tuple[Path, AutoencoderRef]:
    """The latents file of the first ``n`` models of the data's training pool
    (:meth:`~deepcad_lit.data.datamodule.CADDataModule.training_pool`: the stream's or the
    mix's, its validation and test vectors left out), ``<ckpt stem>.latents.pool<n>.h5``
    beside the checkpoint, computed if missing or stale (another checkpoint, other ids, a
    pool of another identity: :func:`~deepcad_lit.data.stream.pool_identity`), by the
    encoder of :func:`ensure_latents` (the data's batches, ``device``). Returns (path, the
    checkpoint's reference). A UsageError naming ``n_option`` when the pool has fewer than
    ``n`` such models; a ValueError when the data has no pool."""
    from deepcad_lit.data.stream import pool_identity

    ref = _reference(ae_ckpt, option, task)
    datamodule.prepare_data()
    pool = datamodule.training_pool(n)
    if pool is None:
        raise ValueError(f"{datamodule.root}: no training pool (data.stream and data.mix are "
                         "off)")
    if len(pool) < n:
        total = len(datamodule.training_pool())
        raise UsageError(f"{n_option}={n} asks for more models than the pool {pool.store.path}"
                         f" has: {total} once its validation and test vectors are left out",
                         f"{n_option}={total} or less, or a larger pool (data.stream.pool, "
                         "data.mix.pool)")
    name = f"pool{int(n)}"
    path = _cached_or_encoded(
        ae_ckpt, ref, latents_path(ae_ckpt, name), name, pool.ids,
        pool_identity(pool.store.path),
        lambda model: encode_pool(model, datamodule, n, device, progress),
        device, overwrite, option, task)
    return path, ref


def run(cfg: DictConfig) -> dict:
    from hydra.utils import instantiate

    if not cfg.get("ckpt"):
        raise ValueError("task=encode needs ckpt=PATH (an autoencoder checkpoint)")
    datamodule = instantiate(cfg.data)
    path, ref = ensure_latents(cfg.ckpt, datamodule, cfg.get("split", "train"),
                               cfg.get("device") or "cpu", bool(cfg.get("overwrite", False)),
                               bool(cfg.get("progress", True)), option="ckpt", task="encode")
    latents = read_latents(path)
    print(f"{len(latents.ids)} latents ({latents.z.shape[1]}-d) of the {latents.split} split "
          f"-> {path}")
    return {"path": str(path), "n": len(latents.ids), "ae_sha256": ref.sha256}
