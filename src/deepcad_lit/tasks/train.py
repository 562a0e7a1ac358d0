"""``task=train`` (the default job): train the autoencoder, test its best checkpoint.

    python -m deepcad_lit [data=...] [model=...] [trainer=...] [+experiment=NAME] [ckpt_path=...]

Seeds everything (``seed``), builds the datamodule, the model (its network sized from the
data's representation), the callbacks, loggers and trainer from their config groups, fits,
then tests the best checkpoint when ``test`` is true (``+train=false ckpt_path=PATH`` tests
that checkpoint without training). The final metrics go to ``<run dir>/metrics.json`` (what
``task=collect`` reads), written atomically: the method, representation, steps, the best
checkpoint and every logged value (nan as null).

Which checkpoint is tested (``select``, :mod:`deepcad_lit.runs.selection`): ``acc_param``
(the default), the checkpoint callback's best by its monitor (``val/acc_param``); ``cd``, the
callback keeps its ``select_top_k`` (5) best by that monitor (``save_top_k``; ``last.ckpt``
and resuming are unchanged), and after the fit, outside the time budget, each is scored on
at most ``select_n`` (100) validation models by ``task=evaluate_ae``'s code
(``split=validation``: decode, build, Chamfer distance by the release's protocol, into
``<run dir>/select/<checkpoint>/``); the one with the lowest median CD over all of them, an
invalid model as infinite (``cd_median_all_x1e3``), ties broken by the release's median CD,
is tested and written as ``best_checkpoint``, with ``selected_by`` and ``selection`` (each
candidate's path, epoch, step, monitored value, CD figures, invalid ratio, ``failed``: why a
candidate that could not be scored ranks last). ``task=equal_budget`` trains through here, so
``select=cd`` there scores the selected checkpoint (and, beside it, the monitor's best:
``monitor_best``). Its cost, measured: 10-16 s after the fit for 5 candidates on the 62
validation models of ``cad_json/0001`` (2 cores); keeping 5 checkpoints costs no steps (one of
the main job's network is 16 MB and saves in ~25 ms). One process only.

Resuming (:func:`~deepcad_lit.runs.training.resume_checkpoint`): ``ckpt_path=PATH``;
``ckpt_path=last``, the run folder's own ``checkpoints/last.ckpt``, else the newest
``last.ckpt`` of the task's earlier runs (``paths.log_dir/<task_name>/runs/*/checkpoints/``);
or no ``ckpt_path`` in a run folder that has a ``last.ckpt`` already (the same
``hydra.run.dir`` again, a requeued job). The step counter, epoch, optimizer and schedule
continue from the checkpoint, and the CSV log carries the earlier run's rows up to the
checkpoint's step (:func:`carry_csv_history`), so the curves
are whole. A checkpoint of another network size or representation is refused with the fix
(:func:`check_checkpoint_fits`), as is a data folder with no data
(:func:`~deepcad_lit.runs.data_check.check_data`).
"""

from __future__ import annotations

import csv
import logging
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from lightning.pytorch.callbacks import LearningRateMonitor
from lightning.pytorch.loggers import CSVLogger
from omegaconf import DictConfig, OmegaConf

from deepcad_lit.cad.errors import UsageError
from deepcad_lit.lit import precision
from deepcad_lit.machine import choose_threads
from deepcad_lit.runs.command import command
from deepcad_lit.runs.data_check import check_data
from deepcad_lit.runs.processes import distributed_request
from deepcad_lit.runs.selection import (keep_top_k, monitored_checkpoint, select_checkpoint,
                                        select_options)
from deepcad_lit.runs.training import (fit_and_test, instantiate_list, resume_checkpoint,
                                       write_metrics)

log = logging.getLogger(__name__)

SHAPELESS = ("dropout",)         # network settings a checkpoint's weights do not depend on


# --- resuming ----------------------------------------------------------------------------


def read_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint as torch's default (``weights_only``) load reads it; a UsageError where
    it cannot."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:   # noqa: BLE001 -- truncated, not a checkpoint, foreign pickle
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UsageError(f"cannot read checkpoint {path} ({type(e).__name__}: {first})",
                         "pass a checkpoint that task=train wrote (its checkpoints/*.ckpt)"
                         ) from e


def _run_choice(ckpt: Path, group: str) -> str | None:
    """The option of ``group`` the checkpoint's own run used (its ``.hydra/hydra.yaml``)."""
    hydra_yaml = ckpt.parent.parent / ".hydra" / "hydra.yaml"
    try:
        return OmegaConf.load(hydra_yaml).hydra.runtime.choices.get(group)
    except Exception:        # noqa: BLE001 -- no such file, or not Hydra's: no hint
        return None


def check_checkpoint_fits(path: str | os.PathLike, net_config: Mapping,
                          representation: str) -> dict:
    """The checkpoint (:func:`read_checkpoint`), or a UsageError with the fix where its
    network (``net_config``) or representation is not this run's."""
    path = Path(path)
    state = read_checkpoint(path)
    hp = state.get("hyper_parameters") or {}
    theirs = dict(hp.get("net_config") or {})
    rep = hp.get("representation", "ours")
    if rep != representation:
        raise UsageError(f"checkpoint {path} is of representation {rep!r}, this run's data "
                         f"is {representation!r}",
                         f"data.representation={rep} (or the experiment it was trained "
                         "with), or a checkpoint of this representation")
    diffs = [f"{k} {theirs[k]} (this run: {net_config.get(k)})" for k in sorted(theirs)
             if k in net_config and k not in SHAPELESS and theirs[k] != net_config.get(k)]
    if diffs:
        model = _run_choice(path, "model")
        raise UsageError(f"checkpoint {path} is of another network size: {', '.join(diffs)}",
                         (f"model={model} (the model it was trained with)" if model else
                          "the model config it was trained with (e.g. model=autoencoder_tiny)")
                         + ", or start a new run without ckpt_path")
    return state


def start_from_release(model, path: str | os.PathLike) -> bool:
    """Load the weights of a DeepCAD release autoencoder file (``ckpt_path=ckpt_epoch*.pth``)
    into ``model`` and return True; False for any other file (a checkpoint to resume).

    A release file holds no Lightning state (loops, schedule), so training starts at step 0
    from its weights (a fine-tuning), with this run's optimizer and schedule. The run's
    network must be the release's architecture of the same sizes."""
    from deepcad_lit.lit.checkpoints import kind_of
    from deepcad_lit.models.release import release_config, state_dict_from_release

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:        # noqa: BLE001 -- not readable: the resume path says why
        return False
    if kind_of(state) != "release_autoencoder":
        return False
    arch = model.net.config.get("arch", "paper")
    if arch != "release":
        raise UsageError(f"ckpt_path={path} is the DeepCAD release's autoencoder; this run's "
                         f"network is the {arch!r} architecture",
                         "add model=autoencoder_release (the release's network) to train "
                         "from its weights")
    weights = state["model_state_dict"]
    theirs = release_config(weights)
    diffs = [f"{k} {v} (this run: {model.net.config.get(k)})" for k, v in theirs.items()
             if model.net.config.get(k) != v]
    if diffs:
        raise UsageError(f"ckpt_path={path} is a release autoencoder of another size: "
                         f"{', '.join(diffs)}", "model=autoencoder_release with its sizes")
    model.net.load_state_dict(state_dict_from_release(weights))
    log.info("ckpt_path=%s: the release's autoencoder; training starts at step 0 from its "
             "weights (a release file holds no optimizer or loop state to resume)", path)
    return True


def _run_dir_of(ckpt: Path) -> Path | None:
    return ckpt.parent.parent if ckpt.parent.name == "checkpoints" else None


def _number(text: str) -> float | int | None:
    if text == "":
        return None
    value = float(text)
    return int(value) if value.is_integer() and "." not in text and "e" not in text else value


def carry_csv_history(loggers: list, output_dir: Path, ckpt: str | os.PathLike,
                      global_step: int) -> int:
    """Carry the CSV rows of the checkpoint's run (those before its ``global_step``; rows
    after it were logged by steps the resumed run does again) into this run's CSV log.

    Call before the loggers' first write: in the same run folder the CSV logger deletes its
    old ``metrics.csv`` when it starts. Returns the rows carried."""
    source_run = _run_dir_of(Path(ckpt))
    carried = 0
    for logger in loggers:
        if not isinstance(logger, CSVLogger) or source_run is None:
            continue
        try:
            rel = Path(logger.log_dir).resolve().relative_to(output_dir.resolve())
        except ValueError:
            continue
        old = source_run / rel / "metrics.csv"
        if not old.is_file():
            continue
        with open(old, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.DictReader(f)
                    if r.get("step") not in (None, "") and int(float(r["step"])) < global_step]
        with warnings.catch_warnings():      # its "previous log files will be deleted":
            warnings.filterwarnings("ignore", message="Experiment logs directory")  # carried
            writer = logger.experiment
        for row in rows:
            step = int(float(row.pop("step")))
            values = {k: _number(v) for k, v in row.items() if k and v not in (None, "")}
            writer.log_metrics(values, step)
        writer.save()
        carried += len(rows)
        log.info("carried %d CSV rows (steps < %d) from %s", len(rows), global_step, old)
    return carried


def run(cfg: DictConfig) -> dict:
    """Train (and test); returns the metrics written to ``metrics.json``."""
    choose_threads(cfg.get("threads"))
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    check_data(cfg.data)
    selection = select_options(cfg)
    if selection.by == "cd" and cfg.get("train", True):
        found = distributed_request(cfg.get("trainer") or {})
        if found is not None:
            raise UsageError(f"select=cd scores the kept checkpoints after the fit on one "
                             f"process; this run asks for {found}",
                             "select=acc_param here, then score the kept checkpoints with "
                             f"{command('task=evaluate_ae', 'ckpt=PATH', 'split=validation')}")

    log.info("data <%s>", cfg.data._target_)
    datamodule: L.LightningDataModule = hydra.utils.instantiate(cfg.data)
    log.info("model <%s>", cfg.model._target_)
    model: L.LightningModule = hydra.utils.instantiate(cfg.model)
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    if not loggers:                  # logger=none: a learning-rate monitor has nowhere to write
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    record: dict[str, Any] = {"selected_by": selection.by if cfg.get("train", True)
                              else "ckpt_path"}
    choose = None
    if selection.by == "cd" and cfg.get("train", True):
        keep_top_k(callbacks, selection.top_k)

        def choose(trainer: L.Trainer, best: str) -> str:
            chosen, found = select_checkpoint(cfg, monitored_checkpoint(trainer.callbacks),
                                              best, selection, output_dir)
            record.update(found)
            return chosen
    ckpt = resume_checkpoint(cfg)
    if ckpt is not None and start_from_release(model, ckpt):
        ckpt = None                         # new training from the release's weights
    if ckpt is not None:
        state = check_checkpoint_fits(ckpt, model.net.config, model.representation.name)
        if cfg.get("train", True):
            carry_csv_history(loggers, output_dir, ckpt, int(state.get("global_step") or 0))
            # Lightning's remarks on a resume that is meant: the same folder holds its own
            # checkpoints; another run's folder leaves that run's top-k list behind
            warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and "
                                                      r"is not empty")
            warnings.filterwarnings("ignore", message=r"The dirpath has changed from")
    log.info("trainer <%s>", cfg.trainer._target_)
    precision.apply(cfg.trainer)
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks,
                                                 logger=loggers or False)
    for logger in loggers:
        logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))

    metrics, best = fit_and_test(cfg, trainer, model, datamodule, ckpt, choose=choose)

    head = {
        "method": cfg.get("method"),
        "experiment": _choice(cfg, "experiment"),
        "representation": model.representation.name,
        "augment": bool(cfg.data.get("augment", False)),
        "seed": cfg.get("seed"),
    }
    return write_metrics(trainer, model, output_dir, head, best, metrics, **record)


# --- the config ---------------------------------------------------------------------------

def _choice(cfg: DictConfig, group: str) -> str | None:
    """The option picked for a config group (``hydra:runtime.choices``), if known."""
    try:
        from hydra.core.hydra_config import HydraConfig
        return HydraConfig.get().runtime.choices.get(group)
    except (ImportError, ValueError):
        return None
