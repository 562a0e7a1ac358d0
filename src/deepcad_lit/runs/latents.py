"""An autoencoder's latents, cached beside its checkpoint: those of a split
(:func:`ensure_latents`, what ``task=encode`` writes) and those of the first models of the
data's training pool (:func:`ensure_pool_latents`), each computed where missing or stale;
which of them the latent GAN trains on (:func:`latent_sources`: ``task=train_lgan``'s
``latents``, the main job's ``gan_latents``)."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from deepcad_lit.cad.errors import UsageError
from deepcad_lit.data.latents import Latents, latents_path, read_latents, write_latents
from deepcad_lit.lit.checkpoint_kinds import AUTOENCODERS, expect
from deepcad_lit.lit.frozen import AutoencoderRef, load_frozen_autoencoder
from deepcad_lit.progress import progress_bar

log = logging.getLogger(__name__)


#: what ``latents`` may be (``task=train_lgan``'s module doc)
LATENTS = ("train", "pool", "train+pool")


def latent_sources(latents: str | None, pool_n, data=None, key: str = "latents",
                   n_key: str = "latents_pool") -> tuple[bool, int | None]:
    """(whether the split's latents are used, how many pool models' latents: None for none)
    of ``latents`` / ``latents_pool`` (``task=train_lgan``'s module doc); with ``data`` (a
    CADDataModule), also that it has a training pool. A UsageError naming ``key`` (or
    ``n_key``) and the fix otherwise; ``key`` / ``n_key``: the keys' names where the caller has them (the main job's
    ``gan_latents``)."""
    value = "train" if latents is None else str(latents).strip()
    if value not in LATENTS:
        raise UsageError(f"{key}={latents} is not a source of the GAN's latents",
                         f"{key}=train (the training split's, the default), {key}=pool (the "
                         f"first {n_key} models of the data's procedural pool) or "
                         f"{key}=train+pool (both)")
    if "pool" not in value:
        return True, None
    try:
        n = None if isinstance(pool_n, bool) else int(pool_n)
    except (TypeError, ValueError):
        n = None
    if n is None or n < 1:
        raise UsageError(f"{n_key}={pool_n} is not a number of pool models",
                         f"{n_key}=N with N >= 1 (16384: a quarter of data=procedural's pool)")
    if data is not None and data.training_pool_path is None:
        raise UsageError(f"{key}={value} trains the GAN on latents of the pool of procedural "
                         f"models the data's training loop reads, but {data.root}'s reads "
                         "its training split alone (no data.stream, no data.mix; point "
                         "clouds turn both off)",
                         f"{key}=train, or data=procedural (its stream's pool), or on real "
                         "data data.mix.share=S (the mix's pool)")
    return value != "pool", n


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
