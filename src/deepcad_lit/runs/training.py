"""Fit, test, resume and the run's ``metrics.json``: what ``task=train``,
``task=train_lgan`` and ``task=train_pc2cad`` share.

:func:`instantiate_list` builds a group of callbacks or loggers; :func:`resume_checkpoint`
finds the checkpoint a run goes on from (``ckpt_path``, ``ckpt_path=last``, the run folder's
own ``last.ckpt``); :func:`fit_and_test` fits and tests the best checkpoint;
:func:`write_metrics` writes ``metrics.json``."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from omegaconf import DictConfig

from deepcad_lit.cad.errors import UsageError

from .records import METRICS_NAME, scalar, write_json

log = logging.getLogger(__name__)


def instantiate_list(cfg: DictConfig | None) -> list[Any]:
    """The objects of a group of ``_target_`` configs (callbacks, loggers); none for null."""
    if not cfg:
        return []
    return [hydra.utils.instantiate(c) for c in cfg.values()
            if isinstance(c, DictConfig) and "_target_" in c]


LAST = "last"                    # ckpt_path=last


def _runs_dir(cfg: DictConfig) -> Path:
    return Path(str(cfg.paths.log_dir)) / str(cfg.get("task_name") or "train") / "runs"


def find_last_checkpoint(cfg: DictConfig) -> Path | None:
    """This run folder's ``checkpoints/last.ckpt``, else the newest ``last.ckpt`` among the
    task's earlier runs (``paths.log_dir/<task_name>/runs/*/checkpoints/``), else None."""
    own = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    if own.is_file():
        return own
    found = [p for p in _runs_dir(cfg).glob("*/checkpoints/last.ckpt") if p.is_file()]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def resume_checkpoint(cfg: DictConfig) -> str | None:
    """The checkpoint to resume (or, with ``train=false``, to test), logged; None for a
    fresh start.

    ``ckpt_path=PATH``: that file; ``ckpt_path=last``: :func:`find_last_checkpoint` (a
    UsageError if there is none); no ``ckpt_path``: the run folder's own
    ``checkpoints/last.ckpt`` if it exists (a rerun in the same ``hydra.run.dir``, or a SLURM
    job requeued after a timeout)."""
    value = cfg.get("ckpt_path")
    own = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    if value is None or str(value) == "":
        if own.is_file():
            path = readable_or_newest(own)
            log.info("resuming from this run folder's own %s", path)
            return str(path)
        return None
    if str(value) == LAST:
        path = find_last_checkpoint(cfg)
        if path is None:
            raise UsageError(f"ckpt_path=last: no last.ckpt in this run folder nor in any "
                             f"earlier run under {_runs_dir(cfg)}/*/checkpoints/",
                             "train first (a run saves checkpoints/last.ckpt as it goes), "
                             "or name the checkpoint: ckpt_path=PATH")
        where = "this run folder" if path == own else f"the newest run, {path.parent.parent}"
        path = readable_or_newest(path)
        log.info("ckpt_path=last: resuming from %s (%s)", path, where)
        return str(path)
    path = Path(str(value))
    if not path.is_file():
        raise UsageError(f"ckpt_path {path} does not exist",
                         "ckpt_path=last resumes the newest run of this task; or pass an "
                         "existing .ckpt file")
    log.info("resuming from %s", path)
    return str(path)


def readable_or_newest(last: Path) -> Path:
    """``last`` if torch can read it, else the newest readable checkpoint beside it (Lightning
    writes checkpoints in place: a run killed while writing leaves ``last.ckpt`` cut short);
    ``last`` itself where none is readable (the error then names it)."""
    candidates = [last] + sorted((p for p in last.parent.glob("*.ckpt") if p != last),
                                 key=lambda p: p.stat().st_mtime, reverse=True)
    for path in candidates:
        try:
            torch.load(path, map_location="cpu", weights_only=True)
        except Exception:    # noqa: BLE001 -- cut short or foreign: try the next
            log.warning("cannot read %s (cut short by a kill while it was written?)", path)
            continue
        return path
    return last


def fit_and_test(cfg: DictConfig, trainer: L.Trainer, model: L.LightningModule,
                 datamodule: L.LightningDataModule, ckpt: str | None,
                 after_fit: Callable[[], None] | None = None,
                 choose: Callable[[L.Trainer, str], str] | None = None
                 ) -> tuple[dict[str, Any], str]:
    """Fit (``cfg.train``, default true; resuming ``ckpt``), then ``after_fit()``; test the
    best checkpoint by the ModelCheckpoint's monitor, or the one ``choose(trainer, that
    best)`` returns (``select=cd``: :func:`~deepcad_lit.runs.selection.select_checkpoint`,
    after the fit, so outside its time budget) (``cfg.test``; with ``train=false``,
    ``ckpt``). Returns (every value logged by the fit, the test's ``test/`` values, the
    tested checkpoint's path or "")."""
    metrics: dict[str, Any] = {}
    if cfg.get("train", True):
        trainer.fit(model=model, datamodule=datamodule, ckpt_path=ckpt)
        metrics.update({k: scalar(v) for k, v in trainer.callback_metrics.items()})
        best = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
        if after_fit is not None:
            after_fit()
        if choose is not None and trainer.is_global_zero:
            best = choose(trainer, best)
    else:                                              # train=false: test ckpt_path
        best = ckpt or ""
    if cfg.get("test"):
        if not best:
            log.warning("no best checkpoint (no ModelCheckpoint, or fast_dev_run): "
                        "testing the current weights")
        trainer.test(model=model, datamodule=datamodule, ckpt_path=best or None)
        metrics.update({k: scalar(v) for k, v in trainer.callback_metrics.items()
                        if k.startswith("test/")})
    return metrics, best


def write_metrics(trainer: L.Trainer, model: L.LightningModule, output_dir: Path,
                  head: dict[str, Any], best: str, metrics: dict[str, Any],
                  **after_best: Any) -> dict[str, Any]:
    """The run's ``metrics.json`` (written by the main process, atomically): ``head``, the
    best checkpoint, ``after_best``, the epochs and steps of the fit, the network's
    parameters, ``metrics``. Returns it."""
    result = {**head, "best_checkpoint": best or None, **after_best, **_progress(trainer, best),
              "parameters": sum(p.numel() for p in model.net.parameters()), "metrics": metrics}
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
