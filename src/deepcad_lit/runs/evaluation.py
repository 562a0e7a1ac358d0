"""Result files scored by a protocol, and their report: what ``task=evaluate_ae`` computes
(its module doc says how), and what the main job, ``task=evaluate_pc2cad`` and checkpoint
selection score with.

:func:`evaluate_predictions` scores result files by each protocol asked for;
:func:`write_report` writes ``per_model.csv``, ``metrics.json`` and ``table.md``;
:func:`default_gt_json` finds the ground truth's JSON; :func:`config_protocols` reads the
protocols a config asks for."""

from __future__ import annotations

import csv
import json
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
from deepcad_lit.cad.workers import build_and_sample, failure_class, sample_clouds, summarize
from deepcad_lit.data.results import (PROTOCOL_LABELS, PROTOCOLS, Prediction, check_protocol,
                                      find_gt_json, prediction_rows)

from .tables import table_lines


CD_SCALE = 1e3          # the tables print CD x 10^3


def _padded(vecs: Sequence[np.ndarray]):
    """(B, 60, 17) int64 tensor of EOS-padded vectors (a vector without EOS gets it)."""
    import torch
    return torch.as_tensor(np.stack([M.pad_vector(np.asarray(v)[: M.MAX_TOTAL_LEN])
                                     for v in vecs]), dtype=torch.long)


def _protocol_list(protocols: str | Sequence[str]) -> list[str]:
    names = [protocols] if isinstance(protocols, str) else list(protocols)
    out: list[str] = []
    for name in names:
        if check_protocol(str(name)) not in out:
            out.append(str(name))
    if not out:
        raise ValueError("protocols: at least one of " + ", ".join(PROTOCOLS))
    return out


def _decode_name(preds: Sequence[Prediction]) -> str | None:
    names = sorted({p.decode for p in preds})
    return None if not names else names[0] if len(names) == 1 else "mixed (" + ", ".join(
        names) + ")"


def evaluate_predictions(preds: Sequence[Prediction], gt_json: str | os.PathLike | None = None,
                         gt_points: str = "auto", n_points: int = 2000, seed: int = 0,
                         workers: int | None = None, timeout: float | None = 30.0,
                         cache_dir: str | os.PathLike | None = None, progress: bool = False,
                         eta: int = 3, trim: float = 0.1, batch_size: int = 64,
                         unreadable: Sequence[tuple[str, str]] = (),
                         protocols: str | Sequence[str] = ("release",)) -> dict[str, Any]:
    """Score result files by each of ``protocols`` (:data:`PROTOCOLS`; the first is the
    headline, the release's by default).

    Returns ``{"summary": {...}, "rows": [per-model dicts], "protocols": {name: {"summary",
    "rows"}}}``: ``summary`` / ``rows`` are the first protocol's, every summary names its
    ``protocol``. The ground truth's clouds are made once for all protocols, and a
    prediction whose solid rows are the same under both is built once.

    ``unreadable``: result files that could not be read ([(file, reason)]); each counts as an
    invalid prediction with no ACC.
    """
    import torch

    from deepcad_lit.metrics import (ChamferDistance, ChamferOverAll, CommandAccuracy,
                                     InvalidRatio, ParameterAccuracy)
    from deepcad_lit.metrics import functional as F

    if gt_points not in ("auto", "json", "vec"):
        raise ValueError(f"gt_points={gt_points!r}: expected auto, json or vec")
    names = _protocol_list(protocols)

    # 1. the rows each protocol scores, and the vectors whose solids it scores
    scored: dict[str, list[np.ndarray]] = {name: [] for name in names}
    built: dict[str, list[np.ndarray | str]] = {name: [] for name in names}
    for p in preds:
        for name in names:
            rows, solid = prediction_rows(p, name)
            scored[name].append(rows)
            built[name].append(solid)

    # 2. clouds of every prediction (per protocol) and ground truth, in one pool
    items: dict[tuple, Any] = {}
    gt_source: list[str] = []
    for k, p in enumerate(preds):
        for name in names:
            if not isinstance(built[name][k], str):     # a str: no solid by the protocol
                items[("pred", name, k)] = built[name][k]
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
    gt_summary = summarize([clouds[key] for key in clouds if key[0] == "gt"])
    pred_summary = summarize([clouds[key] for key in clouds if key[0] == "pred"])
    decode = _decode_name(preds)
    own_eos = sum(p.cut_at_own_eos for p in preds)

    reports: dict[str, dict[str, Any]] = {}
    cd_seconds = 0.0
    for name in names:
        # 3. ACC_cmd / ACC_param on the vectors (per model, then the mean over models)
        rows: list[dict[str, Any]] = []
        acc_cmd_metric, acc_param_metric = CommandAccuracy(), ParameterAccuracy(tolerance=eta)
        for start in range(0, len(preds), batch_size):
            chunk = preds[start:start + batch_size]
            out = _padded(scored[name][start:start + batch_size])
            gt = _padded([p.gt_vec for p in chunk])
            acc_cmd_metric.update(out, gt)
            acc_param_metric.update(out, gt)
            cmd = F.command_accuracy_per_model(out, gt)
            param = F.parameter_accuracy_per_model(out, gt, tolerance=eta)
            for p, c, a in zip(chunk, cmd.tolist(), param.tolist()):
                rows.append({"id": p.id, "file": str(p.path), "protocol": name,
                             "decode": p.decode,
                             "acc_cmd": c if math.isfinite(c) else None,
                             "acc_param": a if math.isfinite(a) else None})

        # 4. Chamfer distance where both clouds exist
        t0 = time.perf_counter()
        cd_metric, invalid_metric = ChamferDistance(trim_proportion=trim), InvalidRatio()
        pairs = []
        for k, row in enumerate(rows):
            pred_cloud = clouds.get(("pred", name, k))
            gt_cloud = clouds.get(("gt", k))
            row["valid"] = pred_cloud is not None and pred_cloud.valid
            row["reason"] = built[name][k] if pred_cloud is None else (pred_cloud.reason or "")
            row["gt_source"] = gt_source[k]
            row["gt_reason"] = "" if gt_cloud is None else (gt_cloud.reason or "")
            if gt_cloud is None:
                row["gt_reason"] = "no ground-truth JSON"
            row["cd_x1e3"] = None
            if row["valid"] and gt_cloud is not None and gt_cloud.valid:
                pairs.append(k)
        invalid_metric.update(torch.tensor([r["valid"] for r in rows]
                                           + [False] * len(unreadable), dtype=torch.bool))
        for start in range(0, len(pairs), batch_size):
            ks = pairs[start:start + batch_size]
            a = torch.as_tensor(np.stack([clouds[("pred", name, k)].points for k in ks]))
            b = torch.as_tensor(np.stack([clouds[("gt", k)].points for k in ks]))
            cd_metric.update(a, b)
        # every model's distance (nan: none), in row order, for the figures over all models
        distances = torch.full((len(rows) + len(unreadable),), math.nan)
        if pairs:      # the metric keeps the per-model values, in update order
            values = torch.cat(cd_metric.values)
            distances[torch.tensor(pairs)] = values.to(distances.dtype)
            for k, cd in zip(pairs, values.tolist()):
                rows[k]["cd_x1e3"] = cd * CD_SCALE
        cd_seconds += time.perf_counter() - t0
        for path, reason in unreadable:
            rows.append({"id": "", "file": path, "protocol": name, "decode": "",
                         "acc_cmd": None, "acc_param": None,
                         "valid": False, "reason": f"unreadable result file: {reason}",
                         "gt_source": "", "gt_reason": "", "cd_x1e3": None})
        over_all = ChamferOverAll()
        over_all.update(distances)
        for row, close in zip(rows, F.is_close(distances).tolist()):
            row["close"] = close

        # 5. the summary
        n = len(rows)
        cd = cd_metric.compute() if pairs else None
        everything = over_all.compute() if n else None
        reports[name] = {"rows": rows, "summary": {
            "protocol": name,
            "protocol_label": PROTOCOL_LABELS[name],
            "decode": decode,
            "models": n,
            "acc_cmd": float(acc_cmd_metric.compute()) if preds else None,
            "acc_param": float(acc_param_metric.compute()) if preds else None,
            "cd_median_x1e3": float(cd["median"]) * CD_SCALE if cd else None,
            "cd_mean_x1e3": float(cd["mean"]) * CD_SCALE if cd else None,
            "cd_trimmed_mean_x1e3": float(cd["trimmed_mean"]) * CD_SCALE if cd else None,
            "cd_trim": trim,
            "cd_models": len(pairs),
            # over all n models, a model with no CD (invalid) as infinite: null when half or
            # more are; and the share within CD <= close_cd_x1e3 (functional.chamfer_over_all)
            "cd_median_all_x1e3": finite_x1e3(everything["median_all"]) if n else None,
            "close_share": float(everything["close_share"]) if n else None,
            "close": sum(r["close"] for r in rows),
            "close_cd_x1e3": F.CLOSE_CD * CD_SCALE,
            "invalid_ratio": float(invalid_metric.compute()) if n else None,
            "invalid": sum(not r["valid"] for r in rows),
            "invalid_by_reason": dict(Counter(failure_class(r["reason"]) for r in rows
                                              if not r["valid"]).most_common()),
            "gt_points": dict(Counter(gt_source)),
            "gt_invalid": gt_summary["invalid"] + gt_source.count("missing"),
            "gt_invalid_by_reason": gt_summary["failures"],
            "unreadable_files": len(unreadable),
            "files_cut_at_own_eos": own_eos,
            "n_points": n_points, "seed": seed, "eta": eta,
        }}
    total_seconds = cloud_seconds + cd_seconds
    for report in reports.values():
        report["summary"].update({
            "clouds": len(clouds),
            "clouds_cached": pred_summary["cached"] + gt_summary["cached"],
            "seconds_clouds": cloud_seconds, "seconds_cd": cd_seconds,
            "models_per_s": len(preds) / total_seconds if total_seconds > 0 else None})
    head = reports[names[0]]
    return {"summary": head["summary"], "rows": head["rows"], "protocols": reports}


def finite_x1e3(value) -> float | None:
    """An unscaled distance as the tables hold it, x 10^3; None where it is not finite (the
    median over all models when half or more are invalid)."""
    value = float(value)
    return value * CD_SCALE if math.isfinite(value) else None


CSV_FIELDS = ("id", "acc_cmd", "acc_param", "cd_x1e3", "close", "valid", "reason", "gt_source",
              "gt_reason", "protocol", "decode", "file")


def summaries_beside(report: dict[str, Any]) -> list[dict[str, Any]]:
    """The summaries of a report's other protocols (after its headline one)."""
    head = report["summary"].get("protocol")
    return [r["summary"] for name, r in (report.get("protocols") or {}).items() if name != head]


def write_report(out_dir: str | os.PathLike, method: str, report: dict[str, Any],
                 paper: dict[str, Any] | None = None) -> dict[str, Path]:
    """``per_model.csv`` (the headline protocol's), ``per_model_<protocol>.csv`` (each
    other protocol's), ``metrics.json`` (the headline summary, and every protocol's under
    ``protocols``) and ``table.md`` in ``out_dir``, each atomically; ``paper``: the paper's
    line, written under ours in the table and kept in metrics.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {name: out_dir / name for name in ("per_model.csv", "metrics.json", "table.md")}
    head = report["summary"].get("protocol")
    others = {name: r for name, r in (report.get("protocols") or {}).items() if name != head}
    for name in others:
        paths[f"per_model_{name}.csv"] = out_dir / f"per_model_{name}.csv"

    def atomic(path: Path, write) -> None:
        tmp = path.with_name(f".tmp-{path.name}")
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            write(f)
        os.replace(tmp, path)

    def write_csv(rows):
        def write(f) -> None:
            w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
            w.writeheader()
            for row in rows:
                w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_FIELDS})
        return write

    atomic(paths["per_model.csv"], write_csv(report["rows"]))
    for name, other in others.items():
        atomic(paths[f"per_model_{name}.csv"], write_csv(other["rows"]))
    extra = {"paper": paper} if paper is not None else {}
    if report.get("protocols"):
        extra["protocols"] = {name: r["summary"] for name, r in report["protocols"].items()}
    atomic(paths["metrics.json"], lambda f: json.dump(
        {"method": method, **report["summary"], **extra}, f, indent=2))
    atomic(paths["table.md"], lambda f: f.write(
        "\n".join(table_lines(method, report["summary"], paper, summaries_beside(report))) + "\n"))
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


def config_protocols(cfg: DictConfig) -> list[str]:
    """The protocols a task's config asks for: ``protocol`` (the headline, default
    ``release``), then ``protocols_beside`` (default ``[strict]``), each once. A name that is
    no protocol is a UsageError."""
    from omegaconf import OmegaConf
    head = str(cfg.get("protocol") or PROTOCOLS[0])
    beside = cfg.get("protocols_beside", ["strict"])
    if beside is None:
        beside = []
    elif OmegaConf.is_list(beside) or isinstance(beside, (list, tuple)):
        beside = [str(x) for x in beside]
    else:
        beside = [str(beside)]
    for name in [head, *beside]:
        if name not in PROTOCOLS:
            raise UsageError(f"protocol {name!r} is not a scoring protocol",
                             "protocol=release (the release's test.py, the tables') or "
                             "protocol=strict; protocols_beside=[strict] or []")
    return _protocol_list([head, *beside])
