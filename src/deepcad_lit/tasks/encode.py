"""``task=encode``: the frozen autoencoder's z of every model of a split, cached beside it.

    python -m deepcad_lit task=encode ckpt=AE.ckpt [split=train] [data=...]

Writes ``<ckpt stem>.latents.<split>.h5`` next to the checkpoint (ids + z, the checkpoint's
hash; :mod:`deepcad_lit.data.latents`), computed once: a file that already holds this
checkpoint's latents of this split of this data is reused (``overwrite=true`` recomputes).
The same code encodes, for ``task=train_lgan latents=pool``, the first N models of the data's
training pool into ``<ckpt stem>.latents.pool<N>.h5``
(:func:`~deepcad_lit.runs.latents.ensure_pool_latents`).
"""

from __future__ import annotations

import logging

from omegaconf import DictConfig

from deepcad_lit.data.latents import read_latents
from deepcad_lit.runs.latents import ensure_latents

log = logging.getLogger(__name__)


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
