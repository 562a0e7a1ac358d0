"""``task=train_pc2cad``: train the point-cloud encoder on a trained autoencoder's latents.

    python -m deepcad_lit task=train_pc2cad ae_ckpt=PATH [data=...] [epochs=200] \\
        [points.noise=0.02] ['+trainer.max_time="00:00:30:00"'] [threads=1]

The structure of ``task=train``: seeds everything, builds the datamodule with point clouds
(``points``: sampled on first use into a cache beside the vectors, each cloud read in
``points.frame``, :mod:`deepcad_lit.cad.frame`; ``points.mix``: procedural clouds mixed
into the training split, their pool made on first use, :mod:`deepcad_lit.data.mix`), the
module (``encoder``: conf/model/pc2cad.yaml, its network sized to the autoencoder's d_z, the
autoencoder frozen, the clouds' frame recorded in its hyperparameters), the
callbacks, loggers and trainer from their groups; fits (resuming from ``ckpt_path`` or the
run folder's ``checkpoints/last.ckpt``), then tests the best checkpoint (by ``monitor``,
val/mse) when ``test`` is true; ``checkpoints/final.ckpt`` keeps the weights as training left
them. ``batch_size``, ``epochs`` and ``monitor`` are the task's own
keys (module doc of the config). The final metrics go to ``<run dir>/metrics.json``
(atomically): the autoencoder (path, hash), steps, the best checkpoint, every logged value.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
import lightning as L
from lightning.pytorch.callbacks import LearningRateMonitor
from omegaconf import DictConfig, OmegaConf, open_dict

from deepcad_lit.lit import precision
from deepcad_lit.machine import choose_threads
from deepcad_lit.runs.command import command, user_overrides
from deepcad_lit.runs.pc2cad import build_datamodule, point_options, write_retrieval_index
from deepcad_lit.runs.processes import one_process_only
from deepcad_lit.runs.training import (fit_and_test, instantiate_list, resume_checkpoint,
                                       write_metrics)

log = logging.getLogger(__name__)

FINAL_NAME = "final.ckpt"


def _monitor(cfg: DictConfig) -> None:
    """Point the checkpoint and early-stopping callbacks at ``cfg.monitor`` (the callbacks
    group is written for the autoencoder's val/acc_param, which this module logs only every
    ``acc_every_n_epochs`` epochs: a monitor ``val/acc_*`` makes that every epoch)."""
    monitor, mode = cfg.get("monitor", "val/mse"), cfg.get("monitor_mode", "min")
    encoder = cfg.get("encoder")
    if str(monitor).startswith("val/acc") and encoder is not None and int(
            encoder.get("acc_every_n_epochs", 1)) != 1:
        # the checkpoint callback needs the figure at every validation
        log.info("monitor=%s: scoring val ACC every epoch (encoder.acc_every_n_epochs 1, "
                 "not %s)", monitor, encoder.acc_every_n_epochs)
        with open_dict(encoder):
            encoder.acc_every_n_epochs = 1
    watchers = ("ModelCheckpoint", "EarlyStopping")
    for c in (cfg.get("callbacks") or {}).values():
        target = str(c.get("_target_", "")) if isinstance(c, DictConfig) else ""
        if target.endswith(watchers) and c.get("monitor"):
            with open_dict(c):
                c.monitor, c.mode = monitor, mode


def run(cfg: DictConfig) -> dict:
    """Train (and test); returns the metrics written to ``metrics.json``."""
    one_process_only(cfg, "train_pc2cad", "its distributed training is not tested",
                     "run it on one process, without the trainer overrides: "
                     + command(*user_overrides(drop=("trainer",)), torchrun=False)
                     + " (trainer=gpu on a GPU); only task=train trains distributed")
    choose_threads(cfg.get("threads"))
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)

    log.info("data <%s> with point clouds %s", cfg.data._target_, point_options(cfg))
    datamodule = build_datamodule(cfg)
    _monitor(cfg)               # before the module: it may ask for val ACC every epoch
    log.info("model <%s>, autoencoder %s", cfg.encoder._target_, cfg.ae_ckpt)
    # the checkpoint records the frame of the clouds it learns from (task=pc2cad follows it)
    model: L.LightningModule = hydra.utils.instantiate(
        cfg.encoder, cloud_frame=datamodule.points["frame"])
    if datamodule.representation.name != model.ae.representation.name:
        raise ValueError(f"the autoencoder's representation {model.ae.representation.name!r} "
                         f"is not the data's {datamodule.representation.name!r} "
                         "(data.representation=...)")
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    if not loggers:
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    trainer_kwargs: dict[str, Any] = {}
    if cfg.get("epochs") is not None:
        trainer_kwargs["max_epochs"] = int(cfg.epochs)
    precision.apply(cfg.trainer, allow_bf16=False)
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks,
                                                 logger=loggers or False, **trainer_kwargs)
    for logger in loggers:
        logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))

    # the weights as training left them: Lightning writes last.ckpt only when a best one
    # is saved, so after the last improvement of the monitor it stops following the run
    final = output_dir / "checkpoints" / FINAL_NAME if cfg.get("train", True) else None
    metrics, best = fit_and_test(  # the final checkpoint whole (weights_only=False: resumable)
        cfg, trainer, model, datamodule, resume_checkpoint(cfg),
        after_fit=lambda: trainer.save_checkpoint(final, weights_only=False))

    head = {
        "method": cfg.get("method") or "PointNet++ -> DeepCAD",
        "ae_ckpt": model.hparams["ae_ckpt"],
        "ae_sha256": model.hparams["ae_sha256"],
        "points": point_options(cfg),
        "train_models": len(datamodule.split_ids.get("train", [])),
        "dropped_points": dict(datamodule.dropped_points),
        "seed": cfg.get("seed"),
    }
    if datamodule.points_mix_dataset is not None:       # points.mix: what the pool gave
        vectors, clouds = datamodule.points_mix_paths()
        head["points_mix"] = {"pool": str(vectors), "clouds": str(clouds),
                              "models": len(datamodule.points_mix_dataset.procedural),
                              "without_cloud": datamodule.points_mix_no_cloud,
                              "held_out": datamodule.points_mix_excluded}
    final_checkpoint = str(final) if final is not None and final.is_file() else None
    if final_checkpoint is not None and trainer.is_global_zero:
        head["retrieval_index"] = str(write_retrieval_index(cfg, model, final.parent))
    return write_metrics(trainer, model, output_dir, head, best, metrics,
                         final_checkpoint=final_checkpoint)


__all__ = ["run", "build_datamodule", "point_options"]
