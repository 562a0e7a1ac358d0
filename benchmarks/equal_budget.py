"""The autoencoder at an equal wall-clock budget: train, select, score -- one row a config.

    .venv/bin/python benchmarks/equal_budget.py --minutes 30 [--data shared0001] [OVERRIDES...]
    .venv/bin/python benchmarks/equal_budget.py --minutes 10 data.batch_size=64 \\
        +experiment=ours,ours_aug,ablation_rel,ablation_trans,ablation_arcmid,ablation_regr

Runs ``python -m deepcad_lit task=equal_budget budget=MINUTES data=DATA OVERRIDES`` (a Hydra
multirun, ``-m``, when an override lists values with commas), which trains within the budget,
keeps the best checkpoint by the checkpoint callback's monitor (validation ACC_param), tests it,
and scores the test ids through ``task=evaluate_ae``'s code: ACC_cmd, ACC_param, median / mean
CD and the invalid ratio by the release's protocol (format.md section 5), the strict protocol
beside it, and the ACC on training models (the train-test gap). Prints one row per run with the
steps done, the minutes used and the machine; a multirun is also collected by ``task=collect``
into the paper's Table 2 layout. The last line is one JSON object: a single run's figures
(``acc_cmd``, ``acc_param``, ``median_cd``, ``invalid_ratio`` as fractions, CD unscaled,
``steps``, ``minutes``, ``cpu``, ...), or for a multirun ``{"runs": [...], "cpu": ...}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--out", default=None,
                        help="run folder (default: logs/equal_budget/<time>)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the run")
    ns = parser.parse_args()
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    out = Path(ns.out or ROOT / "logs" / "equal_budget" / stamp).resolve()
    multirun = any("," in o.split("=", 1)[-1] for o in ns.overrides if "=" in o)
    cmd = [sys.executable, "-m", "deepcad_lit", *(["-m"] if multirun else []),
           "task=equal_budget", f"budget={ns.minutes:g}", f"data={ns.data}", *ns.overrides,
           f"hydra.sweep.dir={out}" if multirun else f"hydra.run.dir={out}"]
    print("$ " + " ".join(cmd), flush=True)
    proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    results = sorted(out.rglob("equal_budget.json"))
    rows = []
    for path in results:
        with open(path, encoding="utf-8") as f:
            rows.append({"run": str(path.parent), **json.load(f)})
    if not rows:
        sys.exit(f"no equal_budget.json under {out} (exit code {proc.returncode})")
    cpu = rows[0]["machine"]["cpu"]
    print(f"\nmachine: {cpu}, {rows[0]['machine']['cores']} cores, torch "
          f"{rows[0]['machine']['torch']}; budget {ns.minutes:g} min; data {ns.data}")
    print(f"{'run':<42} {'steps':>6} {'min':>5} | release protocol: {'cmd':>6} {'param':>6} "
          f"{'medCD e3':>8} {'meanCD e3':>9} {'inv %':>6} | strict: {'cmd':>6} {'param':>6} "
          f"{'inv %':>6} | train: {'cmd':>6} {'param':>6}")
    for r in rows:
        name = " ".join(o for o in r.get("overrides", []) if not o.startswith(("budget=", "data=",
                                                                                 "task=")))
        s, t = r.get("strict") or {}, r.get("train") or {}
        print(f"{(name or r['method'] or '-')[:42]:<42} {r['steps']:>6} {r['minutes']:>5.1f} | "
              f"{'':>17} {_p(r['acc_cmd'])} {_p(r['acc_param'])} {_e3(r['median_cd']):>8} "
              f"{_e3(r['mean_cd']):>9} {_p(r['invalid_ratio'])} | {'':>7} {_p(s.get('acc_cmd'))} "
              f"{_p(s.get('acc_param'))} {_p(s.get('invalid_ratio'))} | {'':>6} "
              f"{_p(t.get('acc_cmd'))} {_p(t.get('acc_param'))}")
    if multirun:
        subprocess.run([sys.executable, "-m", "deepcad_lit", "task=collect", f"runs={out}",
                        f"hydra.run.dir={out}/collect"], cwd=ROOT)
        print(json.dumps({"runs": [_flat(r) for r in rows], "cpu": cpu, "minutes": ns.minutes}))
    else:
        print(json.dumps({**_flat(rows[0]), "cpu": cpu}))
    sys.exit(proc.returncode)


def _flat(r: dict) -> dict:
    keys = ("acc_cmd", "acc_param", "median_cd", "mean_cd", "invalid_ratio", "steps",
            "minutes", "budget", "method", "overrides", "run", "train_test_gap_acc_cmd",
            "train_test_gap_acc_param")
    out = {k: r.get(k) for k in keys}
    out["strict"] = r.get("strict")
    out["train"] = r.get("train")
    out["lightning_test"] = r.get("lightning_test")
    return out


def _p(v) -> str:
    return f"{100 * v:6.2f}" if isinstance(v, (int, float)) else f"{'-':>6}"


def _e3(v) -> str:
    return f"{1000 * v:.2f}" if isinstance(v, (int, float)) else "-"


if __name__ == "__main__":
    main()
