"""``task=train_lgan``: train the latent GAN on a frozen autoencoder's latents.

    python -m deepcad_lit task=train_lgan ae_ckpt=AE.ckpt [data=...] [budget=MINUTES]
    python -m deepcad_lit +experiment=lgan ae_ckpt=AE.ckpt

The latents of the data's ``split`` (train) come from ``task=encode``'s cache beside the
checkpoint, computed first if missing. The GAN's checkpoint records the autoencoder (path and
sha256). Writes, in the run dir: ``checkpoints/last.ckpt`` (+ periodic ones), ``lgan.ckpt``
(the final weights, what ``task=generate ckpt=...`` takes), ``metrics.json`` (iterations, the
last logged losses) and ``lgan_curves.png`` when a CSV logger ran.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import hydra
import lightning as L
from omegaconf import DictConfig, open_dict

from deepcad_lit.data.latents import LatentDataModule
from deepcad_lit.lit import precision
from deepcad_lit.machine import choose_threads

from .encode import ensure_latents
from .train import (_scalar, command, instantiate_list, one_process_only, resume_checkpoint,
                    user_overrides, write_json)

log = logging.getLogger(__name__)

FINAL_NAME = "lgan.ckpt"


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("ae_ckpt"):
        raise ValueError("task=train_lgan needs ae_ckpt=PATH (an autoencoder checkpoint)")
    one_process_only(cfg, "train_lgan", "the latent GAN is a small MLP on cached latents",
                     "run it on one process, without the trainer overrides: "
                     + command(*user_overrides(drop=("trainer",)), torchrun=False)
                     + " (trainer=gpu on a GPU); only task=train trains distributed")
    choose_threads(cfg.get("threads"))
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    t0 = time.perf_counter()

    data = hydra.utils.instantiate(cfg.data)
    path, ref = ensure_latents(cfg.ae_ckpt, data, cfg.get("split", "train"),
                               cfg.get("device") or "cpu",
                               progress=bool(cfg.get("progress", True)), task="train_lgan")
    latents = LatentDataModule(data, path, ref.sha256, cfg.get("split", "train"),
                               int(cfg.get("lgan_batch_size", 256)), int(cfg.seed or 0))
    with open_dict(cfg):
        if cfg.model.generator.get("d_z") is None:
            cfg.model.generator.d_z = latents.d_z
    model = hydra.utils.instantiate(cfg.model, ae_ckpt=ref.path, ae_sha256=ref.sha256)
    if model.d_z != latents.d_z:
        raise ValueError(f"the GAN makes {model.d_z}-d latents; the autoencoder's are "
                         f"{latents.d_z}-d (model.generator.d_z)")
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    precision.apply(cfg.trainer, allow_bf16=False)
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks,
                                                 logger=loggers or False)
    log.info("latent GAN on %d %s latents of %s (autoencoder %s, sha256 %s...)",
             len(latents.latents.ids), latents.split, data.root, ref.path, ref.sha256[:12])
    trainer.fit(model=model, datamodule=latents, ckpt_path=resume_checkpoint(cfg))
    final = output_dir / "checkpoints" / FINAL_NAME
    trainer.save_checkpoint(final, weights_only=False)   # whole: a resume can start from it

    metrics = {k: _scalar(v) for k, v in trainer.callback_metrics.items()}
    result = {"method": cfg.get("method") or "l-GAN", "checkpoint": str(final),
              "ae_ckpt": ref.path, "ae_sha256": ref.sha256,
              "iterations": int(model.iterations_done), "critic_steps": int(model.critic_steps),
              "latents": str(path), "n_latents": len(latents.latents.ids),
              "seconds": time.perf_counter() - t0, "metrics": metrics}
    curves = _plot(trainer, output_dir)
    if curves:
        result["curves"] = str(curves)
    if trainer.is_global_zero:
        write_json(output_dir / "metrics.json", result)
    log.info("latent GAN: %d iterations (%d critic steps) in %.0fs -> %s",
             result["iterations"], result["critic_steps"], result["seconds"], final)
    return result


def _plot(trainer: L.Trainer, output_dir: Path) -> Path | None:
    """The losses and the Wasserstein estimate against the step, from the CSV logger."""
    from lightning.pytorch.loggers import CSVLogger

    csv = next((Path(lg.log_dir) / "metrics.csv" for lg in trainer.loggers
                if isinstance(lg, CSVLogger)), None)
    if csv is None or not csv.is_file():
        return None
    import csv as csv_module

    from .plots import plot_series

    with open(csv, newline="", encoding="utf-8") as f:
        rows = list(csv_module.DictReader(f))
    series = {}
    for name in ("train/loss_critic", "train/loss_generator", "train/wasserstein"):
        xy = [(float(r["step"]), float(r[name])) for r in rows if r.get(name) not in (None, "")]
        if xy:
            series[name.split("/")[1]] = ([x for x, _ in xy], [y for _, y in xy])
    if not series:
        return None
    return plot_series(series, output_dir / "lgan_curves.png", title="latent GAN",
                       xlabel="step", ylabel="value")
