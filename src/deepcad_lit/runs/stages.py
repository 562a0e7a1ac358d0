"""A job's config for a stage that another task's settings run: a copy writing into the
stage's folder (:func:`stage_cfg`), the main job's autoencoder (:func:`autoencoder_stage_cfg`,
which ``task=equal_budget`` trains with too), a checkpoint scored as ``task=evaluate_ae``
does (:func:`evaluate_cfg`)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from .registry import task_settings


def stage_cfg(cfg: DictConfig, output_dir: Path, **values: Any) -> DictConfig:
    """A copy of ``cfg`` writing into ``output_dir``, with dotted keys set."""
    sub = copy.deepcopy(cfg)
    with open_dict(sub):
        sub.paths.output_dir = str(output_dir)
        for key, value in values.items():
            OmegaConf.update(sub, key, value, force_add=True)
    return sub


def autoencoder_stage_cfg(cfg: DictConfig, output_dir: Path, minutes: float | None,
                          **values: Any) -> DictConfig:
    """The config ``task=train`` runs for the autoencoder within ``minutes`` (None: its own
    schedule): ``cfg`` with that budget and, where the recipe says ``schedule_to_budget``
    (``conf/experiment/main.yaml``) and there is a budget, no ``model.scheduler``, so the
    learning rate follows the budget (``callbacks.time_budget``). The main job's stage 1 and
    ``task=equal_budget`` build theirs here."""
    values = {"budget": minutes, **values}
    if minutes is not None and cfg.get("schedule_to_budget"):
        values["model.scheduler"] = None         # the schedule is sized to the budget
    return stage_cfg(cfg, output_dir, **values)


def evaluate_cfg(cfg: DictConfig, out_dir: Path, ckpt: str) -> DictConfig:
    """``cfg`` as ``task=evaluate_ae`` composes it (its settings read from
    ``conf/task/evaluate_ae.yaml``), scoring ``ckpt`` into ``out_dir``."""
    task = task_settings("evaluate_ae")
    sub = copy.deepcopy(cfg)
    OmegaConf.set_struct(sub, False)
    merged = OmegaConf.merge(sub, task, {"ckpt": ckpt, "method": cfg.get("method") or "Ours"})
    with open_dict(merged):
        merged.paths.output_dir = str(out_dir)
        if cfg.get("eval_workers") is not None:
            merged.workers = cfg.eval_workers
    return merged
