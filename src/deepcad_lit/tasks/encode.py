"""``task=encode``: the frozen autoencoder's z of every model of a split, cached beside it.

    python -m deepcad_lit task=encode ckpt=AE.ckpt [split=train] [data=...]

Writes ``<ckpt stem>.latents.<split>.h5`` next to the checkpoint (ids + z, the checkpoint's
hash; :mod:`deepcad_lit.data.latents`), computed once: a file that already holds this
checkpoint's latents of this split of this data is reused (``overwrite=true`` recomputes).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from deepcad_lit.data.latents import Latents, latents_path, read_latents, write_latents
from deepcad_lit.lit.frozen import AutoencoderRef, load_frozen_autoencoder
from deepcad_lit.progress import progress_bar

log = logging.getLogger(__name__)


def encode_split(model, datamodule, split: str = "train", device: str = "cpu",
                 progress: bool = True) -> tuple[list[str], np.ndarray]:
    """(ids, z (M, d_z) float32) of every model of ``split``, in the split's order."""
    import torch

    if datamodule.representation.name != model.representation.name:
        raise ValueError(f"the autoencoder's representation {model.representation.name!r} is "
                         f"not the data's {datamodule.representation.name!r} "
                         "(data.representation=...)")
    datamodule.setup("fit" if split in ("train", "validation") else "test")
    loader = datamodule.dataloader(split, shuffle=False)
    ids, zs = [], []
    with progress_bar(f"encode {split}", len(loader), enabled=progress,
                      transient=True) as update, torch.no_grad():
        for batch in loader:
            if len(batch["command"]):
                zs.append(model.encode(batch["command"].to(device),
                                       batch["args"].to(device)).float().cpu().numpy())
                ids += list(batch["id"])
            update(advance=1)
    z = np.concatenate(zs) if zs else np.zeros((0, model.net.config["d_z"]), np.float32)
    return ids, z


def ensure_latents(ae_ckpt: str | os.PathLike, datamodule, split: str = "train",
                   device: str = "cpu", overwrite: bool = False, progress: bool = True,
                   option: str = "ae_ckpt", task: str | None = None
                   ) -> tuple[Path, AutoencoderRef]:
    """The latents file of ``split`` for this checkpoint (of task=train, or the release's
    ``.pth``) and data, computed if missing or stale. Returns (path, the checkpoint's
    reference). A file that is no autoencoder: a CheckpointError naming ``option``."""
    from deepcad_lit.lit.checkpoints import AUTOENCODERS, expect

    expect(ae_ckpt, AUTOENCODERS, option, task)
    ref = AutoencoderRef.of(ae_ckpt)
    path = latents_path(ae_ckpt, split)
    datamodule.prepare_data()
    datamodule.setup("fit" if split in ("train", "validation") else "test")
    expected = sorted(datamodule.split_ids[split])
    if path.is_file() and not overwrite:
        try:
            cached = read_latents(path)
            if cached.ae_sha256 == ref.sha256 and sorted(cached.ids) == expected:
                log.info("latents of %d %s models: %s (cached)", len(cached.ids), split, path)
                return path, ref
            log.info("%s is stale (another checkpoint or split); recomputing", path)
        except Exception as e:                       # a corrupt cache is recomputed
            log.warning("%s: %s; recomputing", path, e)
    model = load_frozen_autoencoder(ae_ckpt, device=device, option=option,
                                    task=task).to(device)
    t0 = time.perf_counter()
    ids, z = encode_split(model, datamodule, split, device, progress)
    write_latents(path, Latents(ids, z, ref.sha256, split, model.representation.name))
    log.info("encoded %d %s models in %.1fs -> %s", len(ids), split,
             time.perf_counter() - t0, path)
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
