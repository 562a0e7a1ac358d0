"""``task=train`` (the default job): train the autoencoder, test its best checkpoint.

    python -m deepcad_lit [data=...] [model=...] [trainer=...] [+experiment=NAME] [ckpt_path=...]

Seeds everything (``seed``), builds the datamodule, the model (its network sized from the
data's representation), the callbacks, loggers and trainer from their config groups, fits,
then tests the best checkpoint when ``test`` is true (``+train=false ckpt_path=PATH`` tests
that checkpoint without training). The final metrics go to ``<run dir>/metrics.json`` (what
``task=collect`` reads), written atomically: the method, representation, steps, the best
checkpoint and every logged value (nan as null).

Which checkpoint is tested (``select``, :mod:`deepcad_lit.tasks.selection`): ``acc_param``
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

Resuming (:func:`resume_checkpoint`): ``ckpt_path=PATH``; ``ckpt_path=last``, the run
folder's own ``checkpoints/last.ckpt``, else the newest ``last.ckpt`` of the task's earlier
runs (``paths.log_dir/<task_name>/runs/*/checkpoints/``); or no ``ckpt_path`` in a run folder
that has a ``last.ckpt`` already (the same ``hydra.run.dir`` again, a requeued job). The step
counter, epoch, optimizer and schedule continue from the checkpoint, and the CSV log carries
the earlier run's rows up to the checkpoint's step (:func:`carry_csv_history`), so the curves
are whole. A checkpoint of another network size or representation is refused with the fix
(:func:`check_checkpoint_fits`), as is a data folder with no data (:func:`check_data`).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from lightning.pytorch.callbacks import LearningRateMonitor
from lightning.pytorch.loggers import CSVLogger
from omegaconf import DictConfig, OmegaConf

from deepcad_lit.cad.atomic import write_text
from deepcad_lit.cad.errors import UsageError
from deepcad_lit.lit import precision
from deepcad_lit.machine import choose_threads

from .selection import keep_top_k, monitored_checkpoint, select_checkpoint, select_options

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


LAST = "last"                    # ckpt_path=last
SHAPELESS = ("dropout",)         # network settings a checkpoint's weights do not depend on
SPLIT_NAME = "train_val_test_split.json"
SPLITS = ("train", "validation", "test")


# --- the data ----------------------------------------------------------------------------

def check_data(data: Mapping) -> None:
    """A UsageError with the fix where the data config points at no data: ``root`` without
    ``vectors.h5`` or ``cad_vec/`` (and nothing to make them from), or no split file.

    Data made on first use (``generate``, or ``convert_from`` until its ``report.json``
    exists) is checked for its source only."""
    root = Path(str(data.get("root")))
    if data.get("generate"):
        return
    source = data.get("convert_from")
    converting = bool(source) and not (root / "report.json").is_file()
    if converting and not Path(str(source)).exists():
        raise UsageError(f"no data at {root}, and nothing to convert it from: its JSON "
                         f"source {source} does not exist",
                         "data.convert_from=DIR (a folder of JSON files), or data=deepcad "
                         "data.root=DIR for vectors you have")
    store = data.get("store")
    if store and not Path(str(store)).exists():
        raise UsageError(f"no vector store at data.store={store}",
                         "data.store=PATH of a packed .h5 or a folder with cad_vec/, or "
                         "data.store=null to read data.root")
    if not converting and not store and not (root / "vectors.h5").is_file() \
            and not (root / "cad_vec").is_dir():
        what = "does not exist" if not root.exists() else "has no vectors.h5, no cad_vec/"
        raise UsageError(
            f"no data at {root} (the folder {what})",
            "download the DeepCAD release's data.tar, unpack it and pass its data folder "
            "(the one with cad_vec/ and train_val_test_split.json): data=deepcad "
            f"data.root=DIR/data; or convert JSON into {root}: python -m deepcad_lit "
            f"task=convert source=JSON_DIR out={root}")
    override = data.get("split_override")
    if isinstance(override, Mapping) and all(name in override for name in SPLITS):
        return
    split = Path(str(data.get("split_file") or root / SPLIT_NAME))
    if not split.is_file() and not isinstance(override, str):
        raise UsageError(f"no split file {split}",
                         f"the release's train_val_test_split.json belongs in {root}, or "
                         "name it: data.split_file=PATH")


# --- resuming ----------------------------------------------------------------------------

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


def fit_and_test(cfg: DictConfig, trainer: L.Trainer, model: L.LightningModule,
                 datamodule: L.LightningDataModule, ckpt: str | None,
                 after_fit: Callable[[], None] | None = None,
                 choose: Callable[[L.Trainer, str], str] | None = None
                 ) -> tuple[dict[str, Any], str]:
    """Fit (``cfg.train``, default true; resuming ``ckpt``), then ``after_fit()``; test the
    best checkpoint by the ModelCheckpoint's monitor, or the one ``choose(trainer, that
    best)`` returns (``select=cd``: :func:`~deepcad_lit.tasks.selection.select_checkpoint`,
    after the fit, so outside its time budget) (``cfg.test``; with ``train=false``,
    ``ckpt``). Returns (every value logged by the fit, the test's ``test/`` values, the
    tested checkpoint's path or "")."""
    metrics: dict[str, Any] = {}
    if cfg.get("train", True):
        trainer.fit(model=model, datamodule=datamodule, ckpt_path=ckpt)
        metrics.update({k: _scalar(v) for k, v in trainer.callback_metrics.items()})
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
        metrics.update({k: _scalar(v) for k, v in trainer.callback_metrics.items()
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


# --- one process or several ------------------------------------------------------------

def distributed_request(trainer: Mapping, environ: Mapping[str, str] = os.environ) -> str | None:
    """How a run asks for more than one training process, in words (None: one process): a
    launcher's ``WORLD_SIZE`` (torchrun, Lightning's own DDP launcher), a distributed
    strategy (``trainer=ddp``, ``trainer=ddp_sim``), several devices or nodes."""
    world = int(environ.get("WORLD_SIZE") or 1)
    if world > 1:
        return f"{world} processes (WORLD_SIZE={world}, e.g. torchrun)"
    strategy = trainer.get("strategy", "auto")
    if isinstance(strategy, Mapping):         # conf/trainer/ddp*.yaml: DDP by its class
        target = str(strategy.get("_target_", ""))
        method = strategy.get("start_method")
        strategy = "ddp" + (f"_{method}" if method not in (None, "popen") else "") \
            if target.endswith("DDPStrategy") else target.rsplit(".", 1)[-1]
    strategy = str(strategy)
    if any(name in strategy.lower() for name in ("ddp", "fsdp", "deepspeed")):
        return f"trainer.strategy={strategy}"
    devices = trainer.get("devices", 1)
    if isinstance(devices, int) and devices > 1 or (
            not isinstance(devices, (int, str)) and len(devices) > 1):
        return f"trainer.devices={devices}"
    if str(devices) in ("-1", "auto") and str(trainer.get("accelerator")) in ("gpu", "cuda"):
        if torch.cuda.device_count() > 1:
            return f"trainer.devices={devices} ({torch.cuda.device_count()} GPUs)"
    if int(trainer.get("num_nodes", 1) or 1) > 1:
        return f"trainer.num_nodes={trainer.get('num_nodes')}"
    return None


def user_overrides(drop: tuple[str, ...] = ()) -> list[str]:
    """The overrides of this command (Hydra's record of it), less those whose key starts
    with one of ``drop``; [] outside a Hydra run."""
    try:
        from hydra.core.hydra_config import HydraConfig
        given = list(HydraConfig.get().overrides.task)
    except (ImportError, ValueError):
        return []
    return [o for o in given if not o.lstrip("+~").startswith(drop)]


def one_process_only(cfg: DictConfig, task: str, why: str, instead: str) -> None:
    """A UsageError, before anything runs, where a task that trains on one process is asked
    for several (:func:`distributed_request`): ``why`` it runs on one, and ``instead``, the
    fix (what to run in its place). Only ``task=train`` trains distributed."""
    found = distributed_request(cfg.get("trainer") or {})
    if found is not None:
        raise UsageError(f"task={task} runs on one process ({why}); this run asks for {found}",
                         instead)


def command(*overrides: str, torchrun: bool | None = None) -> str:
    """``python -m deepcad_lit OVERRIDES`` as a user types it (quoted where the shell needs
    it); ``torchrun`` (None: as this process was launched) its torchrun form."""
    import shlex
    if torchrun is None:
        torchrun = "TORCHELASTIC_RUN_ID" in os.environ
    if torchrun:
        launcher = f"torchrun --nproc_per_node {os.environ.get('LOCAL_WORLD_SIZE', 'N')} -m"
    else:
        launcher = "python -m"
    return " ".join([launcher, "deepcad_lit", *(shlex.quote(o) for o in overrides)])


def recipe_command(minutes: float | None, schedule_to_budget: bool) -> str:
    """``task=train`` with the main job's recipe (``+experiment=main``) and this command's
    overrides, within ``minutes`` (the schedule sized to them where ``schedule_to_budget``, as
    :func:`deepcad_lit.tasks.main.autoencoder_stage_cfg` does): the autoencoder of the main
    job or of ``task=equal_budget``, trained distributed."""
    budget = [] if minutes is None else [f"budget={minutes:g}"] + (
        ["model.scheduler=null"] if schedule_to_budget else [])
    return command("task=train", "+experiment=main", *budget,
                   *user_overrides(drop=("task=", "budget")))


BEST_HINT = "RUN: that run's folder, BEST: its metrics.json's best_checkpoint"


def _choice(cfg: DictConfig, group: str) -> str | None:
    """The option picked for a config group (``hydra:runtime.choices``), if known."""
    try:
        from hydra.core.hydra_config import HydraConfig
        return HydraConfig.get().runtime.choices.get(group)
    except (ImportError, ValueError):
        return None
