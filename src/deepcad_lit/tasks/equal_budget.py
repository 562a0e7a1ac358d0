"""``task=equal_budget``: train the autoencoder for a wall-clock budget, then score it the
way the tables do -- one row that compares configurations at equal cost.

    python -m deepcad_lit task=equal_budget budget=30 data=shared0001 [+experiment=...] [...]
    python -m deepcad_lit -m task=equal_budget budget=10 data=shared0001 \\
        +experiment=ours,ours_aug,ablation_rel,ablation_trans,ablation_arcmid,ablation_regr

(``benchmarks/equal_budget.py`` wraps this and prints the rows.) Stages, in the run folder:

1. ``task=train`` within ``budget`` minutes (:class:`~deepcad_lit.lit.callbacks.TimeBudget`;
   the model's own learning-rate schedule, or, with ``model.scheduler=null``, a warm-up and
   cosine decay sized to the budget), its best checkpoint (the checkpoint callback's monitor;
   ``select=cd``: the lowest validation CD of its ``select_top_k`` best, scored after the
   training, conf/task/train.yaml) tested by Lightning on the test split;
2. ``task=evaluate_ae``'s code on that checkpoint (``evaluate_ae/``): ACC_cmd, ACC_param,
   median / mean CD, invalid ratio by the release's protocol, the strict one beside it;
3. the same ACC on ``n_train_scored`` training models (no augmentation): the gap between the
   train and test ACC says how much the model memorises.

The training config is the one the main job's autoencoder stage builds
(:func:`~deepcad_lit.runs.stages.autoencoder_stage_cfg`): with ``+experiment=main`` (the main
job's recipe) and ``budget=5.4`` it trains exactly as ``python -m deepcad_lit`` does.
``threads=N`` sets torch's threads (the benchmark's ``--side-by-side`` runs: 1); by default
(``auto``) the cores free at start (:func:`~deepcad_lit.machine.choose_threads`).

Writes ``equal_budget.json``: the row (fractions; CD unscaled, as ``median_cd``; beside it,
over all test models with an invalid one as infinite, ``cd_median_all_x1e3``, x 10^3 as its
name says, null when half or more are invalid, and ``close_share``, the share within CD
20 x 10^-3), the strict row, the steps, the minutes, the precision trained in, the machine,
the overrides of the run, where the validation loss left its early plateau
(:func:`plateau_end`, from the run's CSV log: ``plateau_end_step``, None if it never did, and
``plateau``, the points it used), the checkpoint scored (``best_checkpoint``) and how it was
chosen (``selected_by``; ``selection``: every candidate's validation figures, with
``select=cd``; there also ``monitor_best``, the test row of the checkpoint the monitor
would have kept, scored beside it: :func:`monitor_best_row`), and the time to quality
(:func:`time_to_quality` of the same log): ``minutes_to_val_acc_cmd_95`` and
``minutes_to_val_acc_param_80``, the wall-clock minutes of training (the time budget's
clock, logged as ``time/minutes`` at each validation) at the first validation with ACC_cmd
>= 95% / ACC_param >= 80%, null where none reached it; ``time_to_quality`` has their steps
and the validations it read (null without a CSV log: not measured).
"""

from __future__ import annotations

import csv
import logging
import math
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from deepcad_lit.machine import choose_threads
from deepcad_lit.machine import describe as machine
from deepcad_lit.runs.command import BEST_HINT, command, recipe_command, user_overrides
from deepcad_lit.runs.processes import one_process_only
from deepcad_lit.runs.records import write_json
from deepcad_lit.runs.registry import task_entry
from deepcad_lit.runs.stages import autoencoder_stage_cfg, evaluate_cfg

log = logging.getLogger(__name__)

RESULT_NAME = "equal_budget.json"


def train_accuracy(ckpt: str, cfg: DictConfig, n: int) -> dict[str, float]:
    """ACC_cmd / ACC_param (the release's protocol, as Lightning's test) of ``ckpt`` on the
    first ``n`` training models, without augmentation."""
    import hydra
    import lightning as L
    import torch
    from torch.utils.data import Subset

    from deepcad_lit.lit import CADAutoencoder

    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.prepare_data()
    datamodule.setup("fit")
    train = datamodule.datasets["train"]
    if getattr(train, "augmenter", None) is not None:
        train.augmenter = None
    loader = datamodule.dataloader("train", shuffle=False)
    loader = torch.utils.data.DataLoader(Subset(train, range(min(n, len(train)))),
                                         batch_size=loader.batch_size,
                                         collate_fn=loader.collate_fn)
    model = CADAutoencoder.load_from_checkpoint(ckpt, map_location="cpu")
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False)
    (result,) = trainer.test(model, dataloaders=loader, verbose=False)
    return {"acc_cmd": float(result["test/acc_cmd"]), "acc_param": float(result["test/acc_param"])}


def _row(summary: dict[str, Any]) -> dict[str, Any]:
    def frac(v):           # evaluate_ae's summaries hold fractions
        return None if v is None else float(v)

    def cd(v):
        return None if v is None else float(v) / 1000.0

    return {"acc_cmd": frac(summary.get("acc_cmd")), "acc_param": frac(summary.get("acc_param")),
            "median_cd": cd(summary.get("cd_median_x1e3")),
            "mean_cd": cd(summary.get("cd_mean_x1e3")),
            "invalid_ratio": frac(summary.get("invalid_ratio")),
            # over all test models (task=evaluate_ae's figures, as it names them: x 10^3)
            "cd_median_all_x1e3": frac(summary.get("cd_median_all_x1e3")),
            "close_share": frac(summary.get("close_share")),
            "protocol": summary.get("protocol")}


def val_losses(csv_path: str | Path) -> list[tuple[int, float]]:
    """(step, ``val/loss``) of every validation in a CSV log (Lightning's ``CSVLogger``: one
    row per logging call, the validation's at the step it ran after), sorted by step; a step
    logged twice (a resumed run) keeps its first value."""
    points: dict[int, float] = {}
    with open(csv_path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            loss, step = row.get("val/loss"), row.get("step")
            if loss in (None, "") or step in (None, ""):
                continue
            value = float(loss)
            if math.isfinite(value):
                points.setdefault(int(float(step)), value)
    return sorted(points.items())


def plateau_end(points: list[tuple[int, float]], reference_step: int = 50,
                drop: float = 0.1) -> dict[str, Any]:
    """Where the validation loss left its early plateau: the first validation after the
    reference (the first at or after ``reference_step``) whose loss is at least ``drop`` (a
    share) below the reference's.

    Returns ``end_step`` / ``end_loss`` (None if it never fell that far), the reference's
    ``reference_step`` / ``reference_loss`` (None where no validation reached
    ``reference_step``), the validations seen, the last one's step and the lowest loss.

    >>> plateau_end([(29, 7.0), (58, 6.4), (87, 6.39), (116, 5.5), (145, 4.0)])["end_step"]
    116
    >>> plateau_end([(29, 7.0), (58, 6.4), (87, 6.3)])["end_step"] is None
    True
    """
    out: dict[str, Any] = {"reference_step": None, "reference_loss": None, "end_step": None,
                           "end_loss": None, "drop": drop, "validations": len(points),
                           "last_step": points[-1][0] if points else None,
                           "min_loss": min((v for _, v in points), default=None)}
    after = [(s, v) for s, v in points if s >= reference_step]
    if not after:
        return out
    (ref_step, ref_loss), rest = after[0], after[1:]
    out.update(reference_step=ref_step, reference_loss=ref_loss)
    for step, loss in rest:
        if loss <= (1.0 - drop) * ref_loss:
            out.update(end_step=step, end_loss=loss)
            break
    return out


def _csv_log(run_dir: Path) -> Path | None:
    """The run's own CSV log (``<run>/csv/**/metrics.csv``, the newest), or None."""
    logs = sorted(run_dir.glob("csv/**/metrics.csv"), key=lambda p: p.stat().st_mtime)
    return logs[-1] if logs else None


def run_plateau(run_dir: Path, reference_step: int = 50, drop: float = 0.1
                ) -> dict[str, Any] | None:
    """:func:`plateau_end` of the run's own CSV log (``<run>/csv/**/metrics.csv``, the
    newest); None without one (``logger=none``)."""
    log_path = _csv_log(run_dir)
    if log_path is None:
        return None
    return {**plateau_end(val_losses(log_path), reference_step, drop), "log": str(log_path)}


# --- time to quality ---------------------------------------------------------------------

#: (the key of equal_budget.json, the validation figure, the level it has to reach): the
#: wall-clock minutes of the first validation at or above the level (the time to quality)
QUALITY_TARGETS = (("minutes_to_val_acc_cmd_95", "val/acc_cmd", 0.95),
                   ("minutes_to_val_acc_param_80", "val/acc_param", 0.80))


def val_curve(csv_path: str | Path, names: tuple[str, ...] | None = None
              ) -> list[dict[str, Any]]:
    """Every validation of a CSV log: ``{"step", name: value or None}`` for ``names`` (the
    figures of :data:`QUALITY_TARGETS` and :data:`~deepcad_lit.lit.callbacks.TIME_KEY`, the
    minutes :class:`~deepcad_lit.lit.callbacks.TimeBudget` logs in the same row), sorted by
    step; a row is a validation's where it has any of the figures; a step logged twice (a
    resumed run) keeps its first row."""
    from deepcad_lit.lit.callbacks import TIME_KEY

    names = names or (*dict.fromkeys(metric for _, metric, _ in QUALITY_TARGETS), TIME_KEY)
    figures = [n for n in names if n != TIME_KEY]
    points: dict[int, dict[str, Any]] = {}
    with open(csv_path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            step = row.get("step")
            if step in (None, "") or all(row.get(n) in (None, "") for n in figures):
                continue
            values: dict[str, Any] = {}
            for name in names:
                v = row.get(name)
                values[name] = float(v) if v not in (None, "") and math.isfinite(
                    float(v)) else None
            points.setdefault(int(float(step)), values)
    return [{"step": step, **values} for step, values in sorted(points.items())]


def time_to_quality(curve: list[dict[str, Any]],
                    targets: tuple[tuple[str, str, float], ...] = QUALITY_TARGETS
                    ) -> dict[str, Any]:
    """When each of ``targets`` was first reached on a validation curve (:func:`val_curve`):
    ``{key: {"metric", "level", "step", "minutes"}}`` -- the step and the logged wall-clock
    minutes of the first validation whose figure is at or above the level, both None where no
    validation reached it (``minutes`` also where that validation carries no time) -- and
    ``validations``, ``timed_validations`` (those with minutes).

    >>> curve = [{"step": 19, "val/acc_cmd": 0.90, "time/minutes": 0.4},
    ...          {"step": 39, "val/acc_cmd": 0.951, "time/minutes": 0.8},
    ...          {"step": 59, "val/acc_cmd": 0.97, "time/minutes": 1.2}]
    >>> out = time_to_quality(curve, (("to_95", "val/acc_cmd", 0.95),
    ...                               ("to_99", "val/acc_cmd", 0.99)))
    >>> out["to_95"]["step"], out["to_95"]["minutes"], out["to_99"]["minutes"]
    (39, 0.8, None)
    """
    from deepcad_lit.lit.callbacks import TIME_KEY

    out: dict[str, Any] = {"validations": len(curve),
                           "timed_validations": sum(p.get(TIME_KEY) is not None for p in curve)}
    for key, metric, level in targets:
        first = next((p for p in curve if p.get(metric) is not None and p[metric] >= level),
                     None)
        out[key] = {"metric": metric, "level": level,
                    "step": first["step"] if first else None,
                    "minutes": first.get(TIME_KEY) if first else None}
    return out


def run_time_to_quality(run_dir: Path) -> dict[str, Any] | None:
    """:func:`time_to_quality` of the run's own CSV log, with its path; None without a log
    (``logger=none``: not measured, which is not "never reached")."""
    log_path = _csv_log(run_dir)
    if log_path is None:
        return None
    return {**time_to_quality(val_curve(log_path)), "log": str(log_path)}


def run(cfg: DictConfig) -> dict[str, Any]:
    if cfg.get("budget") is None:
        raise ValueError("task=equal_budget needs budget=MINUTES")
    data = [o for o in user_overrides() if o.lstrip("+~").startswith("data")]
    score = command("task=evaluate_ae", "ckpt=RUN/checkpoints/BEST.ckpt", *data)
    one_process_only(cfg, "equal_budget", "it compares configurations at equal wall-clock "
                     "cost on one process",
                     "the same on one process: "
                     f"{command(*user_overrides(drop=('trainer',)), torchrun=False)}; or train "
                     f"distributed within the budget: {recipe_command(cfg.budget, True)}, then "
                     f"score it: {score} ({BEST_HINT})")
    run_dir = Path(cfg.paths.output_dir)
    choose_threads(cfg.get("threads"))
    stage = autoencoder_stage_cfg(cfg, run_dir, float(cfg.budget), test=True)
    t0 = time.perf_counter()
    trained = task_entry("train")(stage)
    minutes = (time.perf_counter() - t0) / 60.0
    best = trained.get("best_checkpoint")
    if not best:
        raise RuntimeError(f"the training in {run_dir} left no best checkpoint")
    report = task_entry("evaluate_ae")(evaluate_cfg(cfg, run_dir / "evaluate_ae", best))
    metrics_path = run_dir / "evaluate_ae" / "metrics.json"
    import json
    with open(metrics_path, encoding="utf-8") as f:
        protocols = json.load(f).get("protocols", {})
    result: dict[str, Any] = {
        **_row(report),
        "strict": _row(protocols["strict"]) if "strict" in protocols else None,
        "lightning_test": {"acc_cmd": trained["metrics"].get("test/acc_cmd"),
                           "acc_param": trained["metrics"].get("test/acc_param")},
        "steps": trained.get("global_step"), "epochs": trained.get("epochs"),
        "minutes": round(minutes, 2), "budget": float(cfg.budget),
        "method": trained.get("method"), "experiment": trained.get("experiment"),
        "seed": trained.get("seed"),
        "precision": str(stage.trainer.precision),     # as train.run resolved it (auto)
        "best_checkpoint": best, "selected_by": trained.get("selected_by"),
        "selection": trained.get("selection"), "machine": machine(),
        "overrides": _overrides(),
    }
    if trained.get("selected_by") == "cd":
        result["monitor_best"] = monitor_best_row(cfg, run_dir, trained.get("selection"),
                                                  best, result)
    opts = cfg.get("plateau") or {}
    plateau = run_plateau(run_dir, int(opts.get("reference_step", 50)),
                          float(opts.get("drop", 0.1)))
    result["plateau"] = plateau
    result["plateau_end_step"] = plateau["end_step"] if plateau else None
    quality = run_time_to_quality(run_dir)
    result["time_to_quality"] = quality
    for key, _, _ in QUALITY_TARGETS:
        result[key] = quality[key]["minutes"] if quality else None
    if int(cfg.get("n_train_scored") or 0) > 0:
        result["train"] = train_accuracy(best, cfg, int(cfg.n_train_scored))
        result["train_test_gap_acc_cmd"] = result["train"]["acc_cmd"] - (result["acc_cmd"] or 0)
        result["train_test_gap_acc_param"] = (result["train"]["acc_param"]
                                              - (result["acc_param"] or 0))
    write_json(run_dir / RESULT_NAME, result)
    log.info("equal budget: %s", {k: result[k] for k in (
        "acc_cmd", "acc_param", "median_cd", "cd_median_all_x1e3", "close_share",
        "invalid_ratio", "steps", "minutes", "plateau_end_step",
        *(key for key, _, _ in QUALITY_TARGETS))})
    return result


def monitor_best_row(cfg: DictConfig, run_dir: Path, selection: dict[str, Any] | None,
                     selected: str, selected_row: dict[str, Any]) -> dict[str, Any] | None:
    """With ``select=cd``: the test row of the checkpoint the monitor would have kept (the
    candidate first by its monitored value, ``rank_in`` 0), scored like the selected one
    into ``evaluate_ae_monitor/`` -- the same training scored both ways, so the selection's
    gain is a paired figure that the machine's load does not touch. ``checkpoint``, and
    ``same_as_selected`` (then the selected row's figures, not scored twice); None where the
    selection names no candidate."""
    first = [c for c in (selection or {}).get("candidates") or [] if c.get("rank_in") == 0]
    if not first:
        return None
    path = str(first[0]["path"])
    if path == str(selected):                         # the row's keys, as _row makes them
        return {**{k: selected_row.get(k) for k in _row({})}, "checkpoint": path,
                "same_as_selected": True}
    log.info("select=cd chose %s; scoring the monitor's best %s on the test split beside it",
             selected, path)
    report = task_entry("evaluate_ae")(evaluate_cfg(cfg, run_dir / "evaluate_ae_monitor", path))
    return {**_row(report), "checkpoint": path, "same_as_selected": False}


def _overrides() -> list[str]:
    try:
        from hydra.core.hydra_config import HydraConfig
        return list(HydraConfig.get().overrides.task)
    except (ImportError, ValueError):
        return []
