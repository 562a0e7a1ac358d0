"""``task=train`` (the default job): train the autoencoder, test its best checkpoint.

    python -m deepcad_lit [data=...] [model=...] [trainer=...] [+experiment=NAME] [ckpt_path=...]

Seeds everything (``seed``), builds the datamodule, the model (its network sized from the
data's representation), the callbacks, loggers and trainer from their config groups, fits
(resuming from ``ckpt_path``, or from the run folder's own ``checkpoints/last.ckpt`` when a
requeued job finds one), then tests the best checkpoint when ``test`` is true
(``+train=false ckpt_path=PATH`` tests that checkpoint without training). The final metrics
go to ``<run dir>/metrics.json`` (what ``task=collect`` reads), written atomically: the
method, representation, steps, the best checkpoint and every logged value (nan as null).
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from lightning.pytorch.callbacks import LearningRateMonitor
from omegaconf import DictConfig, OmegaConf

from deepcad_lit.cad.atomic import write_text

log = logging.getLogger(__name__)

METRICS_NAME = "metrics.json"


def instantiate_list(cfg: DictConfig | None) -> list[Any]:
    """The objects of a group of ``_target_`` configs (callbacks, loggers); none for null."""
    if not cfg:
        return []
    return [hydra.utils.instantiate(c) for c in cfg.values()
            if isinstance(c, DictConfig) and "_target_" in c]


def _scalar(value: Any) -> float | int | str | None:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None                                   # JSON has no nan; "not measured"
    return value


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` to ``path`` atomically (temp file + os.replace)."""
    write_text(path, json.dumps(data, indent=2, sort_keys=True))


def resume_checkpoint(cfg: DictConfig) -> str | None:
    """``ckpt_path`` if given, else the run folder's ``checkpoints/last.ckpt`` if it exists
    (a SLURM job requeued after a timeout runs again in the same folder)."""
    if cfg.get("ckpt_path"):
        path = Path(str(cfg.ckpt_path))
        if not path.is_file():
            raise FileNotFoundError(f"ckpt_path {path} does not exist")
        return str(path)
    last = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    return str(last) if last.is_file() else None


def run(cfg: DictConfig) -> dict:
    """Train (and test); returns the metrics written to ``metrics.json``."""
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)

    log.info("data <%s>", cfg.data._target_)
    datamodule: L.LightningDataModule = hydra.utils.instantiate(cfg.data)
    log.info("model <%s>", cfg.model._target_)
    model: L.LightningModule = hydra.utils.instantiate(cfg.model)
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    if not loggers:                  # logger=none: a learning-rate monitor has nowhere to write
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    log.info("trainer <%s>", cfg.trainer._target_)
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks,
                                                 logger=loggers or False)
    for logger in loggers:
        logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))

    metrics: dict[str, Any] = {}
    if cfg.get("train", True):
        trainer.fit(model=model, datamodule=datamodule, ckpt_path=resume_checkpoint(cfg))
        metrics.update({k: _scalar(v) for k, v in trainer.callback_metrics.items()})
        best = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
    else:                                              # train=false: test ckpt_path
        best = resume_checkpoint(cfg) or ""
    if cfg.get("test"):
        if not best:
            log.warning("no best checkpoint (no ModelCheckpoint, or fast_dev_run): "
                        "testing the current weights")
        trainer.test(model=model, datamodule=datamodule, ckpt_path=best or None)
        metrics.update({k: _scalar(v) for k, v in trainer.callback_metrics.items()
                        if k.startswith("test/")})

    rep = model.representation
    result = {
        "method": cfg.get("method"),
        "experiment": _choice(cfg, "experiment"),
        "representation": rep.name,
        "augment": bool(cfg.data.get("augment", False)),
        "seed": cfg.get("seed"),
        "best_checkpoint": best or None,
        **_progress(trainer, best),
        "parameters": sum(p.numel() for p in model.net.parameters()),
        "metrics": metrics,
    }
    if trainer.is_global_zero:
        write_json(output_dir / METRICS_NAME, result)
        log.info("metrics: %s -> %s", metrics, output_dir / METRICS_NAME)
    return result


def _progress(trainer: L.Trainer, best: str) -> dict[str, int | None]:
    """``epochs`` and ``global_step`` of the fit. Processes that ``ddp_spawn`` started send
    back the weights and the metrics but not the loop counters; the main process then reads
    them from the newest checkpoint (None without one)."""
    if trainer.global_step > 0:
        return {"epochs": trainer.current_epoch, "global_step": trainer.global_step}
    ckpt = trainer.checkpoint_callback
    candidates = [best]
    if ckpt is not None and ckpt.dirpath:
        candidates.append(os.path.join(ckpt.dirpath, "last.ckpt"))
    existing = [p for p in candidates if p and os.path.isfile(p)]
    if not existing:
        return {"epochs": trainer.current_epoch, "global_step": trainer.global_step}
    state = torch.load(max(existing, key=os.path.getmtime), map_location="cpu", weights_only=True)
    return {"epochs": state.get("epoch", 0) + 1, "global_step": state.get("global_step")}


def _choice(cfg: DictConfig, group: str) -> str | None:
    """The option picked for a config group (``hydra:runtime.choices``), if known."""
    try:
        from hydra.core.hydra_config import HydraConfig
        return HydraConfig.get().runtime.choices.get(group)
    except (ImportError, ValueError):
        return None
