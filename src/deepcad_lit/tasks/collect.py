"""``task=collect runs=DIR``: one table of a sweep's runs, in the layout of the paper's Table 2.

    python -m deepcad_lit task=collect runs=logs/train/multiruns/2026-01-01_00-00-00 [out=DIR]

Reads every ``metrics.json`` under ``runs``: a training run's (``task=train``: the test split's
``test/acc_cmd``, ``test/acc_param``, else the validation values) and an evaluation's
(``task=evaluate_ae``: ``acc_cmd``, ``acc_param``, ``cd_median_x1e3``, ``invalid_ratio``, and
over all test models ``cd_median_all_x1e3`` and ``close_share``).
An evaluation belongs to the training run whose folder holds it, else to the one training run
of its method; an evaluation with no such run is a row of its own. Writes ``table.md`` and
``table.csv`` into ``out`` (default: ``runs``), the rows as ``task=evaluate_ae`` prints its
line: ACC in %, median CD x 10^3, invalid in %, then the median CD x 10^3 over all test models
(an invalid one as infinite) and the close share in %, each labelled by the protocol of its
evaluation (a method's rows named by their seed, in seed order, where it has several), and
the paper's Table 2 line of the method after ours. A value no run has is "-": nothing is
invented. Beside it ``table_seeds.md``: a row per method, each figure the median over its runs
(seeds) with (min-max), its failed runs counted, the paper's line after it.

A run that failed is a row too, marked ``failed`` with its reason, not left out: a Hydra job
folder (``.hydra/config.yaml``) of a training or evaluation task that holds ``failed.json``
(:mod:`deepcad_lit.run_status`: the CLI writes it when the job raises; a multirun goes on
with the other jobs), or that has no ``metrics.json`` at all (killed; or still running).
Rows follow the paper's order of methods (Ours+Aug, Ours, Alt-ArcMid, Alt-Trans, Alt-Rel,
Alt-Regr), Ours on the paper's network (``+experiment=ours_paper``) after Ours, then any other
method by name; several runs of one method are listed each.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from deepcad_lit.run_status import failure_record, read_failure
from deepcad_lit.runs.records import METRICS_NAME
from deepcad_lit.runs.tables import TABLE_HEADER, TABLE_RULE, cd_cell, percent, table_line

log = logging.getLogger(__name__)

PAPER_ORDER = ("Ours+Aug", "Ours", "Alt-ArcMid", "Alt-Trans", "Alt-Rel", "Alt-Regr")
#: the paper's Table 2 (format.md section 6): ACC and invalid as fractions, CD x 10^3
PAPER_TABLE2 = {
    "Ours+Aug": (0.9950, 0.9798, 0.752, 0.0272), "Ours": (0.9936, 0.9747, 0.787, 0.0330),
    "Alt-ArcMid": (0.9934, 0.9731, 0.790, 0.0326), "Alt-Trans": (0.9933, 0.9756, 0.792, 0.0330),
    "Alt-Rel": (0.9933, 0.9766, 0.863, 0.0351), "Alt-Regr": (None, None, 2.142, 0.0432)}
#: Ours trained on the paper's own network (conf/experiment/ours_paper.yaml), where the six
#: methods train on the release's: listed after Ours (the paper has no row of its own for it)
PAPER_NETWORK_OURS = "Ours, paper's network"
ROW_ORDER = (*PAPER_ORDER[:2], PAPER_NETWORK_OURS, *PAPER_ORDER[2:])
VALUES = ("acc_cmd", "acc_param", "cd_median_x1e3", "invalid_ratio", "cd_median_all_x1e3",
          "close_share")
#: the tasks whose run folders are rows of the table (a folder of theirs without a result
#: is a failed run)
COLLECTED_TASKS = ("train", "equal_budget", "evaluate_ae")
REASON_CHARS = 90            # of a failure's reason in the table (the CSV has all of it)


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _first(metrics: dict, *names: str) -> float | None:
    for name in names:
        value = _number(metrics.get(name))
        if value is not None:
            return value
    return None


def read_metrics(path: Path) -> dict[str, Any]:
    """One ``metrics.json`` as a record: ``kind`` (train | evaluate), ``method``, the
    ``VALUES`` it has (None where absent) and its ``run`` folder."""
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError("not a JSON object")
    record: dict[str, Any] = {"run": path.parent, "method": data.get("method"),
                              "seed": data.get("seed")}
    if isinstance(data.get("metrics"), dict):                 # task=train
        metrics = data["metrics"]
        record.update(kind="train",
                      acc_cmd=_first(metrics, "test/acc_cmd", "val/acc_cmd"),
                      acc_param=_first(metrics, "test/acc_param", "val/acc_param"),
                      **{k: None for k in VALUES[2:]})
        record["method"] = record["method"] or data.get("experiment") or data.get("representation")
    else:                                                     # task=evaluate_ae
        record.update(kind="evaluate", protocol=data.get("protocol"),
                      **{k: _number(data.get(k)) for k in VALUES})
    record["method"] = str(record["method"] or path.parent.name)
    return record


def _owner(evaluation: dict, trains: list[dict]) -> dict | None:
    """The training run an evaluation belongs to (module doc), or None."""
    for train in trains:
        if train["run"] in evaluation["run"].parents:
            return train
    same = [t for t in trains if t["method"] == evaluation["method"]]
    return same[0] if len(same) == 1 else None


# --- failed runs -------------------------------------------------------------------------

def _yaml(path: Path) -> dict:
    import yaml
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as e:
        log.warning("cannot read %s: %s", path, e)
        return {}
    return data if isinstance(data, dict) else {}


def _job_method(folder: Path, config: dict) -> str:
    """A job folder's method as ``task=train`` names it: ``method``, else the experiment
    chosen, else the representation, else the folder's name."""
    choices = ((_yaml(folder / ".hydra" / "hydra.yaml").get("hydra") or {}).get("runtime")
               or {}).get("choices") or {}
    return str(config.get("method") or choices.get("experiment")
               or (config.get("data") or {}).get("representation") or folder.name)


def failed_runs(runs: Path, results: list[Path]) -> list[dict[str, Any]]:
    """The failed runs under ``runs`` (module doc): one record each (``kind`` failed,
    ``method``, ``reason``, ``run``); ``results``: the ``metrics.json`` files found."""
    out = []
    for config_path in sorted(runs.rglob(".hydra/config.yaml")):
        folder = config_path.parent.parent
        config = _yaml(config_path)
        if config.get("task_name") not in COLLECTED_TASKS:
            continue                      # task=collect's own folder, other tasks' runs
        data = failure_record(folder)
        if data is not None:
            reason = read_failure(folder)
        elif not any(folder == r.parent or folder in r.parents for r in results):
            data, reason = {}, (f"no {METRICS_NAME}: the run stopped before its end "
                                "(killed), or it is still running")
        else:
            continue
        out.append({"kind": "failed", "run": folder, "reason": reason,
                    "method": str(data.get("method") or _job_method(folder, config)),
                    "seed": config.get("seed"), **{k: None for k in VALUES}})
    return out


# --- the table ---------------------------------------------------------------------------

def collect_runs(runs: str | os.PathLike) -> list[dict[str, Any]]:
    """The table's rows (``method``, ``seed``, ``VALUES``, ``protocol``, ``status`` ok |
    failed, ``reason``, ``run``) for every run under ``runs``."""
    runs = Path(runs)
    if not runs.is_dir():
        raise FileNotFoundError(f"runs folder {runs} does not exist")
    records = []
    paths = sorted(runs.rglob(METRICS_NAME))
    for path in paths:
        try:
            records.append(read_metrics(path))
        except (OSError, ValueError) as e:             # json.JSONDecodeError is a ValueError
            log.warning("skipping %s: %s", path, e)
    failures = failed_runs(runs, paths)
    if not records and not failures:
        raise FileNotFoundError(f"no readable {METRICS_NAME} under {runs}: nothing to collect")
    trains = [r for r in records if r["kind"] == "train"]
    rows = [dict(r) for r in trains]
    by_run = {id(t): row for t, row in zip(trains, rows)}
    for evaluation in (r for r in records if r["kind"] == "evaluate"):
        owner = _owner(evaluation, trains)
        if owner is None:
            rows.append(dict(evaluation))
            continue
        row = by_run[id(owner)]
        for key in VALUES:              # the training run's own test ACC first, then these
            if row[key] is None:
                row[key] = evaluation[key]
        row["protocol"] = evaluation.get("protocol")     # Lightning's test scores the same
    for failure in failures:
        # a run with a result and failed.json (e.g. trained, then its evaluation raised):
        # its row keeps what it has and is marked failed; else the failure is a row of its own
        mine = [r for r in rows if Path(r["run"]) == failure["run"]
                or failure["run"] in Path(r["run"]).parents]
        for row in mine:
            row.update(status="failed", reason=failure["reason"])
        if not mine:
            rows.append(failure | {"status": "failed"})
    rank = {m: i for i, m in enumerate(ROW_ORDER)}
    rows.sort(key=lambda r: (rank.get(r["method"], len(rank)), r["method"],
                             r.get("seed") is None, _seed_key(r.get("seed")), str(r["run"])))
    return [{"method": r["method"], "seed": r.get("seed"), **{k: r[k] for k in VALUES},
             "protocol": r.get("protocol"), "status": r.get("status", "ok"),
             "reason": r.get("reason"), "run": str(r["run"])}
            for r in rows]


def row_label(row: dict[str, Any], seed: bool = False) -> str:
    """The method cell of a row: the method (with ``seed``, and the row's seed known:
    ``METHOD, seed S``, which tells a method's runs apart), and for a failed run
    ``(failed: REASON)``, the reason cut to :data:`REASON_CHARS` and kept out of the
    Markdown table's syntax."""
    name = row["method"]
    if seed and row.get("seed") is not None:
        name = f"{name}, seed {row['seed']}"
    if row.get("status") != "failed":
        return name
    reason = " ".join(str(row.get("reason") or "").split()).replace("|", "/")
    if len(reason) > REASON_CHARS:
        reason = reason[:REASON_CHARS - 3].rstrip() + "..."
    return f"{name} (failed: {reason})"


def _seed_key(seed: Any) -> tuple[int, str]:
    """Seeds in numeric order (a multirun's job folders 0, 1, ..., 10 sort as text)."""
    return (int(seed), "") if isinstance(seed, int) and not isinstance(seed, bool) else (
        0, str(seed))


def row_labels(rows: list[dict[str, Any]]) -> list[str]:
    """Each row's method cell (:func:`row_label`), a method with more than one row labelled
    by seed."""
    methods = [r["method"] for r in rows]
    return [row_label(r, methods.count(r["method"]) > 1) for r in rows]


def paper_line(method: str) -> str | None:
    """The paper's Table 2 line of ``method`` (labelled "(paper)"), or None."""
    if method not in PAPER_TABLE2:
        return None
    acc_cmd, acc_param, cd, invalid = PAPER_TABLE2[method]
    return table_line(f"{method} (paper)", {"acc_cmd": acc_cmd, "acc_param": acc_param,
                                            "cd_median_x1e3": cd, "invalid_ratio": invalid})


def to_markdown(rows: list[dict[str, Any]]) -> str:
    """Our rows in the paper's order, each method's paper line after its last row."""
    lines = [TABLE_HEADER, TABLE_RULE]
    for i, (r, label) in enumerate(zip(rows, row_labels(rows))):
        lines.append(table_line(label, r))
        last = i + 1 == len(rows) or rows[i + 1]["method"] != r["method"]
        if last and paper_line(r["method"]):
            lines.append(paper_line(r["method"]))
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict[str, Any]]) -> str:
    """The same cells as the Markdown table, each row's status (ok | failed), the whole
    reason of a failure, and its run folder."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    header = [c.strip() for c in TABLE_HEADER.strip("|").split("|")]
    writer.writerow(header + ["status", "reason", "run"])
    for r, label in zip(rows, row_labels(rows)):
        cells = [c.strip() for c in table_line(label, r).strip().strip("|").split("|")]
        writer.writerow(cells + [r.get("status", "ok"), r.get("reason") or "", r["run"]])
    return buf.getvalue()


def by_method(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per method, in the rows' order: ``method``, ``runs`` (its runs that ended
    with a result), ``failed`` (its failed runs), and for each of ``VALUES`` the (median,
    min, max) over those runs that have it (None where none has; a failed run's partial
    figures are not counted), and ``protocol`` (its runs' evaluation protocols)."""
    import statistics

    groups: dict[str, dict[str, Any]] = {}
    for r in rows:
        g = groups.setdefault(r["method"], {"method": r["method"], "ok": [], "failed": 0})
        if r["status"] == "failed":
            g["failed"] += 1
        else:
            g["ok"].append(r)
    out = []
    for g in groups.values():
        entry = {"method": g["method"], "runs": len(g["ok"]), "failed": g["failed"],
                 "protocol": sorted({str(r["protocol"]) for r in g["ok"] if r["protocol"]})}
        for key in VALUES:
            values = [r[key] for r in g["ok"] if r[key] is not None]
            entry[key] = ((statistics.median(values), min(values), max(values))
                          if values else None)
        out.append(entry)
    return out


SEEDS_HEADER = ("| method | runs | ACC_cmd | ACC_param | median CD | invalid % | "
                "median CD, all | close % |")


def seeds_markdown(entries: list[dict[str, Any]]) -> str:
    """The per-method table (:func:`by_method`): each cell the median over the method's runs
    and, where they differ, (min-max); then the method's paper line."""
    def cell(value, fmt) -> str:
        if value is None:
            return "-"
        median, lo, hi = value
        return fmt(median) if lo == hi else f"{fmt(median)} ({fmt(lo)}-{fmt(hi)})"

    formats = {"acc_cmd": percent, "acc_param": percent, "cd_median_x1e3": cd_cell,
               "invalid_ratio": percent, "cd_median_all_x1e3": cd_cell,
               "close_share": percent}
    lines = [SEEDS_HEADER, "|---|---|---|---|---|---|---|---|"]
    for e in entries:
        runs = f"{e['runs']}" + (f" ({e['failed']} failed)" if e["failed"] else "")
        label = e["method"] + (f" ({', '.join(e['protocol'])} protocol)" if e["protocol"]
                               else "")
        lines.append(f"| {label} | {runs} | "
                     + " | ".join(cell(e[k], formats[k]) for k in VALUES) + " |")
        if e["method"] in PAPER_TABLE2:
            acc_cmd, acc_param, cd, invalid = PAPER_TABLE2[e["method"]]
            lines.append(f"| {e['method']} (paper) | | {percent(acc_cmd)} | "
                         f"{percent(acc_param)} | {cd_cell(cd)} | {percent(invalid)} | - | - |")
    return "\n".join(lines) + "\n"


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def collect(runs: str | os.PathLike, out: str | os.PathLike | None = None) -> dict[str, Any]:
    """Write ``table.md`` and ``table.csv`` of the runs under ``runs`` into ``out``."""
    rows = collect_runs(runs)
    out = Path(out) if out else Path(runs)
    out.mkdir(parents=True, exist_ok=True)
    markdown = to_markdown(rows)
    methods = by_method(rows)
    seeds = seeds_markdown(methods)
    _write_text(out / "table.md", markdown)
    _write_text(out / "table.csv", to_csv(rows))
    _write_text(out / "table_seeds.md", seeds)
    failed = [r for r in rows if r["status"] == "failed"]
    log.info("%d runs%s -> %s\n%s\nper method, the median (min-max) over its runs -> %s\n%s",
             len(rows), f", {len(failed)} failed" if failed else "", out / "table.md",
             markdown, out / "table_seeds.md", seeds)
    for r in failed:
        log.warning("failed run %s (%s): %s", r["run"], r["method"], r["reason"])
    return {"rows": rows, "markdown": markdown, "methods": methods, "seeds_markdown": seeds,
            "out": str(out)}


def run(cfg: DictConfig) -> dict[str, Any]:
    """``runs`` (mandatory), ``out`` (optional) from the config."""
    return collect(cfg.runs, cfg.get("out"))
