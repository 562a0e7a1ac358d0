"""``task=evaluate_ae``: the autoencoder's Table 2 line (ACC_cmd, ACC_param, CD, invalid).

    python -m deepcad_lit task=evaluate_ae predictions=DIR [gt_json=DIR] [method=Ours]
    python -m deepcad_lit task=evaluate_ae ckpt=PATH [data=...]   # reconstructs first

Scored as format.md section 5 says:

- ACC_cmd, ACC_param (eta = 3 levels, discrete parameters exactly) per model over the ground
  truth's rows before its first EOS, then the mean over models (a model with nothing to score
  has no ACC_param and is left out of that mean);
- Chamfer distance between 2000 points on the predicted solid and 2000 on the ground truth's,
  in the normalised [-1, 1] space with no centring; median (the headline), mean and 10%
  trimmed mean, printed x 10^3, over the models where both clouds exist;
- invalid ratio: the share of predictions with no solid or no cloud.

Ground-truth points come from the unquantised JSON model where its file is found under
``gt_json`` (the release's way: the JSON solid scaled by ``seq.normalization_scale()``), else
from the ``gt_vec`` of the result file; ``gt_points=json|vec`` forces one. ``metrics.json``
says how many came from each. The JSON may be DeepCAD's or Fusion 360 Gallery's (each file
read by the reader its content asks for, :func:`deepcad_lit.cad.fusion360.load_cad_json`):
``data=fusion360`` is the paper's cross-dataset test, and its table gets the paper's Table 4
line beside ours (:data:`PAPER_ROWS`). Outputs in the run dir: ``per_model.csv``,
``metrics.json``, ``table.md`` (the paper's layout), and the table on stdout. A result file
that cannot be read is named in the log and counted invalid; the run goes on.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from omegaconf import DictConfig

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.errors import UsageError
from deepcad_lit.cad.fusion360 import build_and_sample_json, is_fusion360_file
from deepcad_lit.cad.workers import (build_and_sample, default_workers, failure_class,
                                     sample_clouds, summarize, warm_up)

from deepcad_lit.data.results import Prediction, find_gt_json, load_predictions

log = logging.getLogger(__name__)

CD_SCALE = 1e3          # the tables print CD x 10^3
TABLE_HEADER = "| method | ACC_cmd | ACC_param | median CD | invalid % |"
TABLE_RULE = "|---|---|---|---|---|"
# The paper's own lines, printed beside ours where the data is the paper's test set:
# Table 4 (DeepCAD trained on its data, tested on Fusion 360 Gallery files).
PAPER_ROWS = {
    "fusion360": {"method": "DeepCAD (paper, Table 4)", "acc_cmd": 0.9790,
                  "acc_param": 0.9645, "cd_median_x1e3": 0.796, "invalid_ratio": 0.0162},
}


# --- inputs ------------------------------------------------------------------------------

def _padded(vecs: Sequence[np.ndarray]):
    """(B, 60, 17) int64 tensor of EOS-padded vectors (a vector without EOS gets it)."""
    import torch
    return torch.as_tensor(np.stack([M.pad_vector(np.asarray(v)[: M.MAX_TOTAL_LEN])
                                     for v in vecs]), dtype=torch.long)


# --- the evaluation ----------------------------------------------------------------------

def evaluate_predictions(preds: Sequence[Prediction], gt_json: str | os.PathLike | None = None,
                         gt_points: str = "auto", n_points: int = 2000, seed: int = 0,
                         workers: int | None = None, timeout: float | None = 30.0,
                         cache_dir: str | os.PathLike | None = None, progress: bool = False,
                         eta: int = 3, trim: float = 0.1, batch_size: int = 64,
                         unreadable: Sequence[tuple[str, str]] = ()) -> dict[str, Any]:
    """Score result files; returns ``{"summary": {...}, "rows": [per-model dicts]}``.

    ``unreadable``: result files that could not be read ([(file, reason)]); each counts as an
    invalid prediction with no ACC.
    """
    import torch

    from deepcad_lit.metrics import (ChamferDistance, CommandAccuracy, InvalidRatio,
                                     ParameterAccuracy)
    from deepcad_lit.metrics import functional as F

    if gt_points not in ("auto", "json", "vec"):
        raise ValueError(f"gt_points={gt_points!r}: expected auto, json or vec")
    rows: list[dict[str, Any]] = []

    # 1. ACC_cmd / ACC_param on the vectors (per model, then the mean over models)
    acc_cmd_metric, acc_param_metric = CommandAccuracy(), ParameterAccuracy(tolerance=eta)
    for start in range(0, len(preds), batch_size):
        chunk = preds[start:start + batch_size]
        out = _padded([p.out_vec for p in chunk])
        gt = _padded([p.gt_vec for p in chunk])
        acc_cmd_metric.update(out, gt)
        acc_param_metric.update(out, gt)
        cmd = F.command_accuracy_per_model(out, gt)
        param = F.parameter_accuracy_per_model(out, gt, tolerance=eta)
        for p, c, a in zip(chunk, cmd.tolist(), param.tolist()):
            rows.append({"id": p.id, "file": str(p.path),
                         "acc_cmd": c if math.isfinite(c) else None,
                         "acc_param": a if math.isfinite(a) else None})

    # 2. clouds of every prediction and ground truth, in one pool
    items: dict[tuple[str, int], Any] = {}
    gt_source: list[str] = []
    for k, p in enumerate(preds):
        items[("pred", k)] = p.out_vec
        json_file = find_gt_json(gt_json, p.id) if gt_points != "vec" else None
        if json_file is not None:
            items[("gt", k)], source = json_file, "json"
        elif gt_points == "json":
            source = "missing"
        else:
            items[("gt", k)], source = p.gt_vec, "vec"
        gt_source.append(source)
    # Fusion 360 ground truths need their own reader in the workers; DeepCAD-only runs keep
    # the default job (and the cloud cache keys every other run shares)
    fusion = any(isinstance(v, (str, os.PathLike)) and str(v).endswith(".json")
                 and is_fusion360_file(v) for k, v in items.items() if k[0] == "gt")
    job = build_and_sample_json if fusion else build_and_sample
    t0 = time.perf_counter()
    clouds = sample_clouds(items, n_points=n_points, seed=seed, workers=workers,
                           timeout=timeout, cache_dir=cache_dir, progress=progress,
                           description="solids + points", job=job)
    cloud_seconds = time.perf_counter() - t0

    # 3. Chamfer distance where both clouds exist
    t0 = time.perf_counter()
    cd_metric, invalid_metric = ChamferDistance(trim_proportion=trim), InvalidRatio()
    pairs = []
    for k, row in enumerate(rows):
        pred_cloud = clouds[("pred", k)]
        gt_cloud = clouds.get(("gt", k))
        row["valid"] = pred_cloud.valid
        row["reason"] = pred_cloud.reason or ""
        row["gt_source"] = gt_source[k]
        row["gt_reason"] = "" if gt_cloud is None else (gt_cloud.reason or "")
        if gt_cloud is None:
            row["gt_reason"] = "no ground-truth JSON"
        row["cd_x1e3"] = None
        if pred_cloud.valid and gt_cloud is not None and gt_cloud.valid:
            pairs.append(k)
    invalid_metric.update(torch.tensor([rows[k]["valid"] for k in range(len(rows))]
                                       + [False] * len(unreadable), dtype=torch.bool))
    for start in range(0, len(pairs), batch_size):
        ks = pairs[start:start + batch_size]
        a = torch.as_tensor(np.stack([clouds[("pred", k)].points for k in ks]))
        b = torch.as_tensor(np.stack([clouds[("gt", k)].points for k in ks]))
        cd_metric.update(a, b)
    if pairs:      # the metric keeps the per-model values, in update order
        for k, cd in zip(pairs, torch.cat(cd_metric.values).tolist()):
            rows[k]["cd_x1e3"] = cd * CD_SCALE
    cd_seconds = time.perf_counter() - t0
    for path, reason in unreadable:
        rows.append({"id": "", "file": path, "acc_cmd": None, "acc_param": None,
                     "valid": False, "reason": f"unreadable result file: {reason}",
                     "gt_source": "", "gt_reason": "", "cd_x1e3": None})

    # 4. the summary
    n = len(rows)
    cd = cd_metric.compute() if pairs else None
    pred_summary = summarize([clouds[("pred", k)] for k in range(len(preds))])
    gt_summary = summarize([clouds[key] for key in clouds if key[0] == "gt"])
    total_seconds = cloud_seconds + cd_seconds
    summary = {
        "models": n,
        "acc_cmd": float(acc_cmd_metric.compute()) if preds else None,
        "acc_param": float(acc_param_metric.compute()) if preds else None,
        "cd_median_x1e3": float(cd["median"]) * CD_SCALE if cd else None,
        "cd_mean_x1e3": float(cd["mean"]) * CD_SCALE if cd else None,
        "cd_trimmed_mean_x1e3": float(cd["trimmed_mean"]) * CD_SCALE if cd else None,
        "cd_trim": trim,
        "cd_models": len(pairs),
        "invalid_ratio": float(invalid_metric.compute()) if n else None,
        "invalid": sum(not r["valid"] for r in rows),
        "invalid_by_reason": dict(Counter(failure_class(r["reason"]) for r in rows
                                          if not r["valid"]).most_common()),
        "gt_points": dict(Counter(gt_source)),
        "gt_invalid": gt_summary["invalid"] + gt_source.count("missing"),
        "gt_invalid_by_reason": gt_summary["failures"],
        "unreadable_files": len(unreadable),
        "n_points": n_points, "seed": seed, "eta": eta,
        "clouds": len(clouds), "clouds_cached": pred_summary["cached"] + gt_summary["cached"],
        "seconds_clouds": cloud_seconds, "seconds_cd": cd_seconds,
        "models_per_s": len(preds) / total_seconds if total_seconds > 0 else None,
    }
    return {"summary": summary, "rows": rows}


# --- reporting ---------------------------------------------------------------------------

def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.2f}"


def paper_row(cfg: DictConfig) -> dict[str, Any] | None:
    """The paper's line for this run's data (``PAPER_ROWS`` by the data config's name, or
    ``paper_row=fusion360``), or None."""
    name = cfg.get("paper_row")
    if name is None:
        try:
            from hydra.core.hydra_config import HydraConfig
            name = HydraConfig.get().runtime.choices.get("data")
        except (ImportError, ValueError):
            name = None
    return PAPER_ROWS.get(str(name)) if name else None


def table_line(method: str, summary: dict[str, Any]) -> str:
    """The row of Table 2: method, ACC_cmd %, ACC_param %, median CD x 10^3, invalid %."""
    cd = summary["cd_median_x1e3"]
    return (f"| {method} | {_pct(summary['acc_cmd'])} | {_pct(summary['acc_param'])} | "
            f"{'-' if cd is None else f'{cd:.3f}'} | {_pct(summary['invalid_ratio'])} |")


CSV_FIELDS = ("id", "acc_cmd", "acc_param", "cd_x1e3", "valid", "reason", "gt_source",
              "gt_reason", "file")


def table_lines(method: str, summary: dict[str, Any],
                paper: dict[str, Any] | None = None) -> list[str]:
    """The Markdown table: header, rule, our line, and the paper's line if given."""
    lines = [TABLE_HEADER, TABLE_RULE, table_line(method, summary)]
    if paper is not None:
        lines.append(table_line(paper["method"], paper))
    return lines


def write_report(out_dir: str | os.PathLike, method: str, report: dict[str, Any],
                 paper: dict[str, Any] | None = None) -> dict[str, Path]:
    """``per_model.csv``, ``metrics.json`` and ``table.md`` in ``out_dir`` (each atomically);
    ``paper``: the paper's line, written under ours in the table and kept in metrics.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {name: out_dir / name for name in ("per_model.csv", "metrics.json", "table.md")}

    def atomic(path: Path, write) -> None:
        tmp = path.with_name(f".tmp-{path.name}")
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            write(f)
        os.replace(tmp, path)

    def write_csv(f) -> None:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for row in report["rows"]:
            w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_FIELDS})

    atomic(paths["per_model.csv"], write_csv)
    extra = {"paper": paper} if paper is not None else {}
    atomic(paths["metrics.json"], lambda f: json.dump(
        {"method": method, **report["summary"], **extra}, f, indent=2))
    atomic(paths["table.md"], lambda f: f.write(
        "\n".join(table_lines(method, report["summary"], paper)) + "\n"))
    return paths


def default_gt_json(cfg: DictConfig) -> str | None:
    """``gt_json``, else the data config's JSON source: ``data.convert_from``, or
    ``data.root/cad_json`` where that folder exists. A ``gt_json`` that is no folder is a
    UsageError (else every ground truth would quietly come from its vector)."""
    if cfg.get("gt_json"):
        if not Path(str(cfg.gt_json)).is_dir():
            raise UsageError(f"gt_json={cfg.gt_json} is not a folder",
                             "gt_json=DIR of the ground truth's JSON files (XXXX/ID.json or "
                             "ID.json), or gt_points=vec to score against the vectors")
        return str(cfg.gt_json)
    data = cfg.get("data") or {}
    for candidate in (data.get("convert_from"),
                      os.path.join(str(data["root"]), "cad_json") if data.get("root") else None):
        if candidate and Path(candidate).is_dir():
            return str(candidate)
    return None


def run(cfg: DictConfig) -> dict[str, Any]:
    gt_json = default_gt_json(cfg) if cfg.get("gt_points", "auto") != "vec" else None
    if cfg.get("workers") != 0:
        warm_up()                  # the workers' kernel imports while torch imports here
    out_dir = Path(cfg.paths.output_dir)
    predictions = cfg.get("predictions")
    if not predictions:
        if not cfg.get("ckpt"):
            raise UsageError("task=evaluate_ae needs something to score",
                             "predictions=DIR (result files of task=reconstruct) or "
                             "ckpt=PATH (an autoencoder checkpoint: reconstructs first)")
        from .reconstruct import run as reconstruct_run
        predictions = cfg.get("out") or str(out_dir / "predictions")
        reconstruct_run(cfg, out=predictions)
    preds, unreadable = load_predictions(predictions)
    if not preds and not unreadable:
        raise UsageError(f"no result files (*.h5) in {predictions}",
                         "predictions=DIR of task=reconstruct's output, or ckpt=PATH")
    for path, reason in unreadable:
        log.warning("unreadable result file %s: %s (counted invalid)", path, reason)
    log.info("%d result files in %s; ground truth points from %s", len(preds) + len(unreadable),
             predictions, f"JSON under {gt_json} where found, else gt_vec" if gt_json
             else "gt_vec")
    report = evaluate_predictions(
        preds, gt_json=gt_json, gt_points=cfg.get("gt_points", "auto"),
        n_points=int(cfg.n_points), seed=int(cfg.seed), workers=cfg.get("workers"),
        timeout=cfg.get("timeout"), cache_dir=cfg.get("cache_dir"),
        progress=bool(cfg.get("progress", True)), eta=int(cfg.get("eta", 3)),
        trim=float(cfg.get("trim", 0.1)), unreadable=unreadable)
    s = report["summary"]
    paper = paper_row(cfg)
    paths = write_report(out_dir, cfg.method, report, paper)
    log.info("kernel + sampling %.1fs, CD %.1fs: %.2f models/s on %s workers (%d of %d clouds "
             "from the cache)", s["seconds_clouds"], s["seconds_cd"], s["models_per_s"] or 0,
             default_workers() if cfg.get("workers") is None else cfg.workers,
             s["clouds_cached"], s["clouds"])
    log.info("ground truth points: %s; %d ground truths invalid %s", s["gt_points"],
             s["gt_invalid"], s["gt_invalid_by_reason"] or "")
    if s["cd_median_x1e3"] is not None:
        log.info("CD x 10^3 over %d models: median %.3f, mean %.3f, trimmed mean (%.0f%%) %.3f",
                 s["cd_models"], s["cd_median_x1e3"], s["cd_mean_x1e3"], 100 * s["cd_trim"],
                 s["cd_trimmed_mean_x1e3"])
    log.info("invalid %d of %d: %s", s["invalid"], s["models"], s["invalid_by_reason"])
    if unreadable:
        log.info("%d unreadable result files among them: %s", len(unreadable),
                 ", ".join(Path(p).name for p, _ in unreadable))
    for line in table_lines(cfg.method, s, paper):
        print(line)
    log.info("wrote %s", ", ".join(str(p) for p in paths.values()))
    return s
