"""``task=collect runs=DIR``: one table of a sweep's runs, in the layout of the paper's Table 2.

    python -m deepcad_lit task=collect runs=logs/train/multiruns/2026-01-01_00-00-00 [out=DIR]

Reads every ``metrics.json`` under ``runs``: a training run's (``task=train``: the test split's
``test/acc_cmd``, ``test/acc_param``, else the validation values) and an evaluation's
(``task=evaluate_ae``: ``acc_cmd``, ``acc_param``, ``cd_median_x1e3``, ``invalid_ratio``).
An evaluation belongs to the training run whose folder holds it, else to the one training run
of its method; an evaluation with no such run is a row of its own. Writes ``table.md`` and
``table.csv`` into ``out`` (default: ``runs``), the rows as ``task=evaluate_ae`` prints its
line: ACC in %, median CD x 10^3, invalid in %, each labelled by the protocol of its evaluation,
and the paper's Table 2 line of the method after ours. A value no run has is "-": nothing is
invented.
Rows follow the paper's order of methods (Ours+Aug, Ours, Alt-ArcMid, Alt-Trans, Alt-Rel,
Alt-Regr), then any other method by name; several runs of one method are listed each.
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

from .evaluate_ae import TABLE_HEADER, TABLE_RULE, table_line
from .train import METRICS_NAME

log = logging.getLogger(__name__)

PAPER_ORDER = ("Ours+Aug", "Ours", "Alt-ArcMid", "Alt-Trans", "Alt-Rel", "Alt-Regr")
#: the paper's Table 2 (format.md section 6): ACC and invalid as fractions, CD x 10^3
PAPER_TABLE2 = {
    "Ours+Aug": (0.9950, 0.9798, 0.752, 0.0272), "Ours": (0.9936, 0.9747, 0.787, 0.0330),
    "Alt-ArcMid": (0.9934, 0.9731, 0.790, 0.0326), "Alt-Trans": (0.9933, 0.9756, 0.792, 0.0330),
    "Alt-Rel": (0.9933, 0.9766, 0.863, 0.0351), "Alt-Regr": (None, None, 2.142, 0.0432)}
VALUES = ("acc_cmd", "acc_param", "cd_median_x1e3", "invalid_ratio")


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
    record: dict[str, Any] = {"run": path.parent, "method": data.get("method")}
    if isinstance(data.get("metrics"), dict):                 # task=train
        metrics = data["metrics"]
        record.update(kind="train",
                      acc_cmd=_first(metrics, "test/acc_cmd", "val/acc_cmd"),
                      acc_param=_first(metrics, "test/acc_param", "val/acc_param"),
                      cd_median_x1e3=None, invalid_ratio=None)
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


def collect_runs(runs: str | os.PathLike) -> list[dict[str, Any]]:
    """The table's rows (``method``, ``VALUES``, ``run``) for every run under ``runs``."""
    runs = Path(runs)
    if not runs.is_dir():
        raise FileNotFoundError(f"runs folder {runs} does not exist")
    records = []
    for path in sorted(runs.rglob(METRICS_NAME)):
        try:
            records.append(read_metrics(path))
        except (OSError, ValueError) as e:             # json.JSONDecodeError is a ValueError
            log.warning("skipping %s: %s", path, e)
    if not records:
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
    rank = {m: i for i, m in enumerate(PAPER_ORDER)}
    rows.sort(key=lambda r: (rank.get(r["method"], len(rank)), r["method"], str(r["run"])))
    return [{"method": r["method"], **{k: r[k] for k in VALUES}, "protocol": r.get("protocol"),
             "run": str(r["run"])} for r in rows]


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
    for i, r in enumerate(rows):
        lines.append(table_line(r["method"], r))
        last = i + 1 == len(rows) or rows[i + 1]["method"] != r["method"]
        if last and paper_line(r["method"]):
            lines.append(paper_line(r["method"]))
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict[str, Any]]) -> str:
    """The same cells as the Markdown table, and each row's run folder."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    header = [c.strip() for c in TABLE_HEADER.strip("|").split("|")]
    writer.writerow(header + ["run"])
    for r in rows:
        cells = [c.strip() for c in table_line(r["method"], r).strip().strip("|").split("|")]
        writer.writerow(cells + [r["run"]])
    return buf.getvalue()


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
    _write_text(out / "table.md", markdown)
    _write_text(out / "table.csv", to_csv(rows))
    log.info("%d runs -> %s\n%s", len(rows), out / "table.md", markdown)
    return {"rows": rows, "markdown": markdown, "out": str(out)}


def run(cfg: DictConfig) -> dict[str, Any]:
    """``runs`` (mandatory), ``out`` (optional) from the config."""
    return collect(cfg.runs, cfg.get("out"))
