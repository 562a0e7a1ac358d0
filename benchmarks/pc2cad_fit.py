"""The fit-checked decode's lever table: which candidate sources find the input's shape, at
fixed point-cloud checkpoints (no training: the rows differ only in their candidates).

    .venv/bin/python benchmarks/pc2cad_fit.py --ckpt A.ckpt [--ckpt B.ckpt ...] \\
        [--data shared0001] [--out DIR] [--row 'LABEL: OVERRIDES' ...] [--noise 0.0 0.02]

For each row and checkpoint: ``python -m deepcad_lit task=evaluate_pc2cad ckpt=C data=DATA
decode=fit ae_reference=false train_fit=false noise=[...] OVERRIDES`` into
``OUT/<row>/ckpt_<k>`` (a finished one, its ``metrics.json`` written, is kept: a killed table
resumes). The default rows: each source alone (``fit.sources=[...]``: rules, retrieval,
noise, nbest) and all of them (the defaults of ``conf/fit/default.yaml``). The candidates are
chosen by their fit to the input cloud alone; the figures score the choice against the
ground truth (release protocol, format.md section 5, on the evaluation's own draw of points).

Prints a table, a row per (row, input setting): min / median over the checkpoints of
ACC_cmd, ACC_param, median CD x 10^3 (valid models), the median over every model (an invalid
one infinite), invalid % (the release protocol), and the same three of the solid as
``task=pc2cad`` writes it, placed on the input cloud's box (``placed_*``); with the CPU's
name. The last
line is one JSON object: ``rows`` ([{label, overrides, noise, runs: [per checkpoint], median,
min}]), ``ckpts``, ``data``, ``cpu``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("acc_cmd", "acc_param", "cd_median_x1e3", "cd_median_all_x1e3", "invalid_ratio")
PLACED = ("cd_median_x1e3", "cd_median_all_x1e3", "invalid_ratio", "close_share")
DEFAULT_ROWS = [
    "rules alone: fit.sources=[rules]",
    "retrieval alone: fit.sources=[retrieval]",
    "noise alone: fit.sources=[noise]",
    "nbest alone: fit.sources=[nbest]",
    "all: ",
]


def parse_row(text: str) -> tuple[str, list[str]]:
    label, _, overrides = text.partition(":")
    return label.strip(), overrides.split()


def slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label).strip("_").lower()


def read_rows(run: Path) -> dict[float, dict] | None:
    """{noise: the fit rows' figures (release protocol)} of one finished evaluation."""
    try:
        ev = json.loads((run / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    out: dict[float, dict] = {}
    for r in ev["rows"]:
        if r.get("decode") != "fit":
            continue
        row = out.setdefault(float(r.get("noise", 0.0)), {})
        if r.get("protocol", "release") == "release":
            row.update({k: r.get(k) for k in FIGURES})
        elif r.get("protocol") == "placed":        # the solid as task=pc2cad writes it
            row.update({f"placed_{k}": r.get(k) for k in PLACED})
    return out or None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--ckpt", action="append", required=True,
                        help="a checkpoint of task=train_pc2cad (repeatable: the seeds)")
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--out", default=None, help="default: logs/pc2cad_fit/<time>")
    parser.add_argument("--row", action="append", default=[], metavar="'LABEL: OVERRIDES'")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.02])
    ns = parser.parse_args()
    out = Path(ns.out or ROOT / "logs" / "pc2cad_fit" /
               time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    rows = [parse_row(r) for r in (ns.row or DEFAULT_ROWS)]
    noise = "[" + ",".join(f"{x:g}" for x in ns.noise) + "]"
    minutes: dict[tuple[str, int], float] = {}
    for label, overrides in rows:
        for k, ckpt in enumerate(ns.ckpt):
            run = out / slug(label) / f"ckpt_{k}"
            if read_rows(run) is not None:
                continue
            cmd = [sys.executable, "-m", "deepcad_lit", "task=evaluate_pc2cad",
                   f"ckpt={Path(ckpt).resolve()}", f"data={ns.data}", "decode=fit",
                   "ae_reference=false", "train_fit=false", f"noise={noise}", "progress=false",
                   *overrides, f"hydra.run.dir={run}"]
            print("$ " + " ".join(cmd), flush=True)
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=ROOT, env=env)
            minutes[(label, k)] = round((time.perf_counter() - t0) / 60, 2)
    from deepcad_lit.machine import cpu_name
    cpu = cpu_name()
    results = []
    for label, overrides in rows:
        per = [read_rows(out / slug(label) / f"ckpt_{k}") for k in range(len(ns.ckpt))]
        for x in ns.noise:
            runs = [dict(p[x], ckpt=ns.ckpt[k], minutes=minutes.get((label, k)))
                    for k, p in enumerate(per) if p and x in p]
            med, low = {}, {}
            for fig in (*FIGURES, *(f"placed_{k}" for k in PLACED)):
                values = [r[fig] for r in runs if r.get(fig) is not None]
                med[fig] = statistics.median(values) if values else None
                low[fig] = min(values) if values else None
            results.append({"label": label, "overrides": overrides, "noise": x, "runs": runs,
                            "median": med, "min": low})
    print(f"\nmachine: {cpu}; data {ns.data}; {len(ns.ckpt)} checkpoints; the fit decode; "
          "min / median over the checkpoints")
    print("| row | noise | ACC_cmd | ACC_param | median CD | median CD (all) | invalid | "
          "placed: median CD | median CD (all) | invalid |")
    print("|---|---|---|---|---|---|---|---|---|---|")

    def cell(r, fig, scale=1.0, fmt="{:.2f}"):
        lo, md = r["min"][fig], r["median"][fig]
        if md is None:
            return "-"
        return f"{fmt.format(scale * lo)} / {fmt.format(scale * md)}"

    for r in results:
        print(f"| {r['label']} | {r['noise']:g} | {cell(r, 'acc_cmd', 100)} | "
              f"{cell(r, 'acc_param', 100)} | {cell(r, 'cd_median_x1e3')} | "
              f"{cell(r, 'cd_median_all_x1e3')} | {cell(r, 'invalid_ratio', 100)} | "
              f"{cell(r, 'placed_cd_median_x1e3')} | {cell(r, 'placed_cd_median_all_x1e3')} | "
              f"{cell(r, 'placed_invalid_ratio', 100)} |")
    print("(%; CD x 10^3; release protocol, then the solid task=pc2cad writes, placed on the "
          "input's box)")
    print(json.dumps({"rows": results, "ckpts": ns.ckpt, "data": ns.data, "cpu": cpu}))


if __name__ == "__main__":
    main()
