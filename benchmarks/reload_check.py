"""Whether each run of a sweep left a checkpoint that reloads and reproduces its own figures.

    .venv/bin/python benchmarks/reload_check.py logs/table2 [--out DIR]

For every ``equal_budget.json`` under the folder (``task=equal_budget``'s runs, a multirun's
included), a fresh process (``python -m deepcad_lit task=reconstruct``) loads the run's
``best_checkpoint`` with the run's data and experiment overrides and decodes the split its
evaluation scored; the rows it writes are compared, model by model, with those of the run's
own evaluation (``evaluate_ae/predictions``). The same rows for every model mean that the
checkpoint is whole and that the run's ACC / CD / invalid figures are what it gives when
loaded again (the scores are a function of those rows).

Prints a line a run; the last line is one JSON object: ``runs`` [{``run``, ``method``,
``seed``, ``checkpoint``, ``models``, ``same``, ``differ``, ``missing``, ``ok``, ``seconds``,
``error``}], ``ok`` (every run), ``cpu``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def compare(ours: Path, theirs: Path) -> dict[str, int]:
    """Model by model, the ``out_vec`` rows of two prediction folders: ``models`` (in
    ``theirs``), ``same``, ``differ``, ``missing`` (in ``ours``)."""
    from deepcad_lit.data.results import prediction_files, read_prediction

    mine = {p.name: p for p in prediction_files(ours)} if ours.is_dir() else {}
    counts = {"models": 0, "same": 0, "differ": 0, "missing": 0}
    for path in prediction_files(theirs):
        counts["models"] += 1
        if path.name not in mine:
            counts["missing"] += 1
            continue
        a = read_prediction(mine[path.name], ("out_vec",)).out_vec
        b = read_prediction(path, ("out_vec",)).out_vec
        counts["same" if a.shape == b.shape and np.array_equal(a, b) else "differ"] += 1
    return counts


def reload_command(row: dict, out: Path) -> list[str]:
    """The fresh process's command line for a run's row (``equal_budget.json``): the run's
    data and experiment overrides (what decides the data and the representation), not the
    rest (budget, seed, launcher: nothing of a decoding); ``overwrite=true``, so a second check
    decodes afresh rather than resume from the first one's files."""
    kept = [o for o in row.get("overrides") or [] if o.split("=", 1)[0].lstrip("+~")
            .split(".")[0] in ("data", "experiment")]
    return [sys.executable, "-m", "deepcad_lit", "task=reconstruct",
            f"ckpt={row['best_checkpoint']}", f"out={out}", "overwrite=true",
            "progress=false", "logger=none",
            f"hydra.run.dir={out.parent / 'hydra'}", *kept]


def check_run(path: Path, out: Path) -> dict:
    row = json.loads(path.read_text(encoding="utf-8"))
    run = path.parent
    result = {"run": str(run), "method": row.get("method"), "seed": row.get("seed"),
              "checkpoint": row.get("best_checkpoint"), "error": None}
    t0 = time.perf_counter()
    proc = subprocess.run(reload_command(row, out / "predictions"), cwd=ROOT, text=True,
                          capture_output=True)
    result["seconds"] = round(time.perf_counter() - t0, 1)
    if proc.returncode != 0:
        result["error"] = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
    result.update(compare(out / "predictions", run / "evaluate_ae" / "predictions"))
    result["ok"] = (result["error"] is None and result["models"] > 0
                    and result["same"] == result["models"])
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, help="a folder of task=equal_budget runs")
    parser.add_argument("--out", type=Path, default=None,
                        help="where the reloads write (default: <runs>/reload_check)")
    args = parser.parse_args(argv)
    from deepcad_lit.machine import cpu_name

    out = args.out or args.runs / "reload_check"
    rows = []
    for i, path in enumerate(sorted(args.runs.rglob("equal_budget.json"))):
        if out in path.parents:
            continue
        result = check_run(path, out / f"{i:02d}")
        rows.append(result)
        print(f"{result['method']} seed {result['seed']}: {result['same']} of "
              f"{result['models']} models decode the same ({result['seconds']} s)"
              + (f"; error: {result['error']}" if result["error"] else ""), flush=True)
    summary = {"runs": rows, "ok": bool(rows) and all(r["ok"] for r in rows),
               "cpu": cpu_name()}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
