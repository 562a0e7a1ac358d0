"""Point cloud to CAD at a wall-clock budget: train, select, score clean and noisy, beside the
autoencoder's own reconstruction of the same ids -- one row a configuration (and seed).

    .venv/bin/python benchmarks/pc2cad_budget.py --minutes 30 --ae AE.ckpt [--data shared0001] \\
        [--seeds 3] [--side-by-side] [--label NAME] [OVERRIDES...]
    .venv/bin/python benchmarks/pc2cad_budget.py --minutes 5 --ae AE.ckpt --seeds 3 \\
        --side-by-side --row 'today:' --row 'dense pool: points.n=8192 points.subsample=2048'

For each seed: ``python -m deepcad_lit task=train_pc2cad ae_ckpt=AE data=DATA budget=MINUTES
seed=i test=false +experiment=pc2cad_cpu OVERRIDES`` (the budget bounds the fit, validation
included, and shapes the learning rate: warm-up over 5%, cosine decay), then
``task=evaluate_pc2cad ckpt=<its best checkpoint>`` on the test ids: the clean clouds, the
noisy ones (0.02 along the normal, one fixed draw a model) and the autoencoder's own
reconstruction of the same ids, each scored by the release's protocol (format.md section 5;
the strict protocol beside it in the run's files) and each decoded both ways
(``task=evaluate_pc2cad``'s ``decode``); ``--decode`` picks the rows read: ``argmax`` (the
paper's, default) or ``rules`` (ours), the same in every row and the autoencoder's. A seed
whose evaluation has no rows of that decode (an older one) is evaluated again. The test
clouds are always the data's standard 2,048-point cache, whatever the training read
(``points.n=8192 points.subsample=2048`` trains on a dense pool), so rows compare.

``--seeds K``: seeds 0..K-1, one after another with torch's threads, or ``--side-by-side``:
two at once, each on one thread (``OMP_NUM_THREADS=1``, ``threads=1``, one evaluation
worker; the point caches are made once before), the setting of a one-core budget.
``--row 'LABEL: OVERRIDES'`` (repeatable): a lever table, each row a configuration (its
overrides after the common ones) in ``OUT/<label>/seed_<i>``; every row's seeds go through one
queue, and a rerun keeps what is finished (a seed's training or evaluation with its
``metrics.json``), so a killed table resumes.

Prints one row a seed (steps; clean / noisy / autoencoder ACC_cmd, ACC_param, median CD x
10^3, invalid; the gap) and, with seeds, the min / median of each. The last line is one JSON
object: ``clean`` and ``noisy`` (each ``acc_cmd``, ``acc_param``, ``median_cd``,
``median_cd_all`` (the median over every model, an invalid one infinite), ``invalid_ratio``;
and ``placed_median_cd``, ``placed_median_cd_all``, ``placed_invalid_ratio``: the solid as
task=pc2cad writes it, placed on the input cloud's box; fractions, CD unscaled), ``ae`` (the same for the autoencoder), ``train_fit`` (each seed's
encoder on its own training clouds: latent MSE, ACC of argmax and rules),
``ae_acc_cmd``, ``gap_cmd`` (= ``ae_acc_cmd`` - clean ``acc_cmd``), ``gap_invalid`` (clean
invalid - the autoencoder's), ``noisy_drop_cmd`` (clean - noisy ACC_cmd), ``steps``,
``minutes``, ``cpu``, ``threads``, ``ae_ckpt``, ``label``, ``overrides``; with seeds the
medians in those keys, ``runs`` (each seed's), ``min`` (the min of each) and ``seeds``; with
rows, ``{"rows": [one such object a row], "cpu": ...}`` after a Markdown table of them.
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
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from equal_budget import _two_at_once, compose_config  # noqa: E402  (the same runner, config)

ROWS = {"clean": "Ours", "noisy": "Ours-noise", "ae": "Autoencoder (same ids)"}
FIGURES = ("acc_cmd", "acc_param", "median_cd", "median_cd_all", "invalid_ratio",
           "placed_median_cd", "placed_median_cd_all", "placed_invalid_ratio")
TOP = ("ae_acc_cmd", "gap_cmd", "gap_invalid", "noisy_drop_cmd", "steps", "minutes")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--ae", help="the autoencoder checkpoint (task=train); required")
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--out", default=None, help="default: logs/pc2cad_budget/<time>")
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--side-by-side", action="store_true",
                        help="two one-thread runs at once")
    parser.add_argument("--label", default=None, help="the row's name (default: overrides)")
    parser.add_argument("--row", action="append", default=[], metavar="'LABEL: OVERRIDES'",
                        help="a configuration of its own (repeatable): its label, a colon, "
                             "its overrides (space-separated) after the common ones (a later "
                             "value wins, e.g. budget=30; seeds=K: this row's seed count); "
                             "every row's seeds share one queue")
    parser.add_argument("--no-recipe", action="store_true",
                        help="leave out +experiment=pc2cad_cpu (a row, or the common "
                             "overrides, naming +experiment=... leaves it out anyway: "
                             "pc2cad_small_data and those over it include it)")
    parser.add_argument("--decode", default="argmax", choices=("argmax", "rules", "fit"),
                        help="the rows read from each evaluation (it scores all three): "
                             "argmax, the paper's (default), rules (ours: the most probable "
                             "vector that the release's command rules accept) or fit (ours: "
                             "candidates checked against the input cloud; the autoencoder's "
                             "row is then its rules decode's)")
    parser.add_argument("--prepare", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the training")
    ns = parser.parse_args()
    if ns.prepare:
        prepare_points(ns.overrides)
        return
    if not ns.ae:
        parser.error("--ae PATH is required (the autoencoder checkpoint whose z is regressed)")
    ae = Path(ns.ae).resolve()
    if not ae.is_file():
        sys.exit(f"--ae {ae}: no such file")
    if ns.seeds < 1:
        sys.exit("--seeds K needs K >= 1")
    out = Path(ns.out or ROOT / "logs" / "pc2cad_budget" /
               time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    one_thread: list[str] = []
    if ns.side_by_side:
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        one_thread = ["threads=1", "points.workers=1"]
    recipe = [] if ns.no_recipe else ["+experiment=pc2cad_cpu"]
    common = ["task=train_pc2cad", f"ae_ckpt={ae}", f"data={ns.data}", f"budget={ns.minutes:g}",
              "test=false", "epochs=100000", *ns.overrides]
    configs = [(label, folder, with_recipe(recipe, ns.overrides, overrides), seeds)
               for label, folder, overrides, seeds in parse_rows(ns)]
    eval_args = ["task=evaluate_pc2cad", f"data={ns.data}"]
    for _, _, overrides, _ in configs:            # each distinct point cache, once
        prepare([*common, *overrides], env)
    prepare(eval_args, env)

    def run_all(commands: dict[str, list[str]], what: str) -> None:
        if ns.side_by_side and len(commands) > 1:     # each one's output in OUT/<what>_logs
            (out / f"{what}_logs").mkdir(exist_ok=True)
            _two_at_once(commands, out / f"{what}_logs", env)
            return
        for cmd in commands.values():
            print("$ " + " ".join(cmd), flush=True)
            subprocess.run(cmd, cwd=ROOT, env=env)

    jobs = {f"{folder}_{s}" if folder else str(s): (out / folder / f"seed_{s}", overrides, s)
            for _, folder, overrides, seeds in configs for s in seeds}
    run_all({key: [sys.executable, "-m", "deepcad_lit", *common, *overrides, *one_thread,
                   f"seed={s}", f"hydra.run.dir={run / 'train'}"]
             for key, (run, overrides, s) in jobs.items()
             if not (run / "train" / "metrics.json").is_file()}, "train")   # finished: kept
    evals = {}
    for key, (run, _, s) in jobs.items():
        best = _best_checkpoint(run / "train")
        if best is None:
            print(f"{run}: no checkpoint", file=sys.stderr)
        elif read_row(run, s, ns.decode) is None:    # not scored, or not with this decode
            evals[key] = [sys.executable, "-m", "deepcad_lit", *eval_args, f"ckpt={best}",
                          *(["workers=1", "points.workers=1"] if ns.side_by_side else []),
                          f"hydra.run.dir={run / 'eval'}"]
    run_all(evals, "eval")
    from deepcad_lit.machine import cpu_name
    cpu = cpu_name()
    results = []
    for label, folder, overrides, seeds in configs:
        rows = [r for r in (read_row(out / folder / f"seed_{s}", s, ns.decode)
                            for s in seeds) if r is not None]
        if not rows:
            print(f"{label}: no scored seed under {out / folder}", file=sys.stderr)
            results.append({"label": label, "overrides": overrides, "failed": list(seeds),
                            "decode": ns.decode})
            continue
        minutes = float([o for o in [*common, *overrides] if o.startswith("budget=")][-1]
                        .split("=", 1)[1])          # the row's own budget= wins
        print_rows(rows, label, cpu, ns, minutes)
        result = summarize(rows) if len(rows) > 1 else dict(rows[0])
        result.update(cpu=cpu, label=label, overrides=[*ns.overrides, *overrides],
                      ae_ckpt=str(ae), data=ns.data, budget_minutes=minutes,
                      decode=ns.decode,
                      mode="side-by-side" if ns.side_by_side else "sequential",
                      threads=1 if ns.side_by_side else None,
                      failed=[s for s in seeds if s not in {r["seed"] for r in rows}])
        if len(rows) > 1:
            result.update(runs=rows, seeds=len(rows))
        results.append(result)
    if len(configs) > 1:
        print_table(results)
    print(json.dumps(results[0] if len(configs) == 1 else {"rows": results, "cpu": cpu}))
    sys.exit(1 if any(r["failed"] for r in results) else 0)


def with_recipe(recipe: list[str], common: list[str], overrides: list[str]) -> list[str]:
    """A row's ``overrides`` (after the ``common`` ones), ``recipe`` (``+experiment=
    pc2cad_cpu``) first unless the row or the common overrides name an experiment of their
    own, which Hydra would refuse as a second value of the group (those experiments include
    pc2cad_cpu). Key overrides win either way: Hydra applies them after every config of the
    defaults list."""
    if any(o.lstrip("+~").startswith("experiment=") for o in [*common, *overrides]):
        return list(overrides)
    return [*recipe, *overrides]


def parse_rows(ns: argparse.Namespace) -> list[tuple[str, str, list[str], range]]:
    """``--row 'LABEL: OVERRIDES'`` -> (label, its folder under OUT, overrides, its seeds:
    ``--seeds`` or the row's own ``seeds=K``); without rows, one of the common overrides
    (folder: OUT itself)."""
    if not ns.row:
        return [(ns.label or " ".join(ns.overrides) or "pc2cad_cpu", "", [], range(ns.seeds))]
    rows = []
    for text in ns.row:
        label, _, rest = text.partition(":")
        folder = "".join(c if c.isalnum() else "_" for c in label.strip()).strip("_").lower()
        if not folder or folder in {r[1] for r in rows}:
            sys.exit(f"--row {text!r}: each row needs a label of its own before the colon")
        overrides, k = [], ns.seeds
        for token in rest.split():
            if token.startswith("seeds="):
                k = int(token.split("=", 1)[1])
            else:
                overrides.append(token)
        rows.append((label.strip(), folder, overrides, range(k)))
    return rows


def print_table(results: list[dict]) -> None:
    """The lever table: one line a row, the median over seeds (min in brackets)."""
    print("\n| row | minutes | seeds | steps | clean ACC_cmd | ACC_param | median CD x1e3 | "
          "invalid | noisy ACC_cmd | noisy invalid | AE ACC_cmd | gap cmd | AE invalid |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        if "clean" not in r:
            print(f"| {r['label']} | | failed | | | | | | | | | | |")
            continue
        low = r.get("min", {})

        def both(key, fig=None, fmt=_p):
            med = r[key][fig] if fig else r[key]
            lo = (low.get(key) or {}).get(fig) if fig else low.get(key)
            return fmt(med) + (f" ({fmt(lo)})" if lo is not None else "")
        print(f"| {r['label']} | {r['budget_minutes']:g} | {r.get('seeds', 1)} | "
              f"{r.get('steps') or '-'} | "
              f"{both('clean', 'acc_cmd')} | {both('clean', 'acc_param')} | "
              f"{_e3(r['clean']['median_cd'])} | {_p(r['clean']['invalid_ratio'])} | "
              f"{both('noisy', 'acc_cmd')} | {_p(r['noisy']['invalid_ratio'])} | "
              f"{_p(r['ae_acc_cmd'])} | {_p(r['gap_cmd'])} | {_p(r['ae']['invalid_ratio'])} |")
    print(f"(median over seeds, min in brackets; %, release protocol; "
          f"{results[0].get('decode', 'argmax')} decode)")


def prepare(overrides: list[str], env: dict) -> None:
    """The data and the point cache of a task's config made once, before runs that would
    otherwise make them at the same time (``--prepare``, in a process of its own: Hydra's
    config is global)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--prepare", *overrides]
    print("$ " + " ".join(cmd), flush=True)
    if subprocess.run(cmd, cwd=ROOT, env=env).returncode != 0:
        sys.exit("could not prepare the data and its point clouds")


def prepare_points(overrides: list[str]) -> None:
    """Compose the task's config from ``overrides`` and make its DataModule's data and point
    clouds, as the task does on first use (evaluate_pc2cad: the test split's only)."""
    from deepcad_lit.tasks.train_pc2cad import build_datamodule

    cfg = compose_config(overrides)
    test_only = cfg.task_name == "evaluate_pc2cad"
    build_datamodule(cfg, **({"max_train": 0, "max_val": 0} if test_only else {})
                     ).prepare_data()


def _best_checkpoint(train_dir: Path) -> str | None:
    metrics = train_dir / "metrics.json"
    if metrics.is_file():
        best = json.loads(metrics.read_text()).get("best_checkpoint")
        if best and Path(best).is_file():
            return best
    final = train_dir / "checkpoints" / "final.ckpt"
    return str(final) if final.is_file() else None


def read_row(folder: Path, seed: int, decode: str = "argmax") -> dict[str, Any] | None:
    """One seed's figures from its training and evaluation ``metrics.json``: the rows of
    ``decode`` (None where the evaluation has none: it is not done, or scored no such rows)."""
    try:
        train = json.loads((folder / "train" / "metrics.json").read_text())
        ev = json.loads((folder / "eval" / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    row: dict[str, Any] = {"seed": seed}
    for key, method in ROWS.items():
        want = "rules" if key == "ae" and decode == "fit" else decode   # no cloud: no fit
        found = [r for r in ev["rows"] if r["method"] == method and
                 r.get("decode", "argmax") == want and
                 r.get("protocol", "release") == "release"]
        if not found:
            return None
        r = found[0]
        cd, cd_all = r.get("cd_median_x1e3"), r.get("cd_median_all_x1e3")
        row[key] = {"acc_cmd": r["acc_cmd"], "acc_param": r["acc_param"],
                    "median_cd": None if cd is None else cd / 1000.0,
                    "median_cd_all": None if cd_all is None else cd_all / 1000.0,
                    "invalid_ratio": r["invalid_ratio"]}
        # the solid as task=pc2cad writes it, placed on the input's box (where evaluated)
        placed = [p for p in ev["rows"] if p["method"] == method and p.get("decode",
                  "argmax") == want and p.get("protocol") == "placed"]
        for fig, src in (("placed_median_cd", "cd_median_x1e3"),
                         ("placed_median_cd_all", "cd_median_all_x1e3"),
                         ("placed_invalid_ratio", "invalid_ratio")):
            value = placed[0].get(src) if placed else None
            row[key][fig] = value / 1000.0 if value is not None and "cd" in fig else value
    row["ae_acc_cmd"] = row["ae"]["acc_cmd"]
    row["gap_cmd"] = row["ae_acc_cmd"] - row["clean"]["acc_cmd"]
    row["gap_invalid"] = row["clean"]["invalid_ratio"] - row["ae"]["invalid_ratio"]
    row["noisy_drop_cmd"] = row["clean"]["acc_cmd"] - row["noisy"]["acc_cmd"]
    row["steps"] = train.get("global_step")
    row["epochs"] = train.get("epochs")
    row["best_checkpoint"] = train.get("best_checkpoint")
    row["minutes"] = _minutes(folder / "train")
    row["test_ids"] = ev.get("test_ids")
    row["train_fit"] = ev.get("train_fit")
    return row


def _minutes(train_dir: Path) -> float | None:
    """The fit's wall-clock minutes (the time budget's record in the run's log)."""
    logs = sorted(train_dir.glob("*.log"))
    start = end = None
    for log in logs:
        for line in log.read_text(errors="replace").splitlines():
            if "time budget:" in line and start is None:
                start = line[1:24]
            if line.startswith("[") and ("metrics:" in line or "best checkpoint" in line):
                end = line[1:24]
    if not (start and end):
        return None
    fmt = "%Y-%m-%d %H:%M:%S,%f"
    from datetime import datetime
    return round((datetime.strptime(end, fmt) - datetime.strptime(start, fmt)).total_seconds()
                 / 60, 2)


def summarize(rows: list[dict]) -> dict[str, Any]:
    """Medians of every figure in the row's keys; ``min`` the min of each."""
    out: dict[str, Any] = {}
    lows: dict[str, Any] = {}
    for key in ROWS:
        out[key], lows[key] = {}, {}
        for fig in FIGURES:
            values = [r[key][fig] for r in rows if r[key][fig] is not None]
            out[key][fig] = statistics.median(values) if values else None
            lows[key][fig] = min(values) if values else None
    for key in TOP:
        values = [r[key] for r in rows if r.get(key) is not None]
        out[key] = statistics.median(values) if values else None
        lows[key] = min(values) if values else None
    out["min"] = lows
    return out


def print_rows(rows: list[dict], label: str, cpu: str, ns: argparse.Namespace,
               minutes: float) -> None:
    print(f"\nmachine: {cpu}; budget {minutes:g} min; data {ns.data}; autoencoder {ns.ae};"
          f" {'two one-thread runs side by side' if ns.side_by_side else 'one run at a time'}")
    print(f"{label}")
    head = " ".join(f"{k + ' cmd':>9} {'param':>6} {'medCD':>6} {'inv':>6}" for k in ROWS)
    print(f"{'seed':>4} {'steps':>6} {'min':>5} | {head} | {'gap cmd':>7} {'noisy-':>6}")

    def cells(r: dict) -> str:
        return " ".join(f"{_p(r[k]['acc_cmd']):>9} {_p(r[k]['acc_param']):>6} "
                        f"{_e3(r[k]['median_cd']):>6} {_p(r[k]['invalid_ratio']):>6}"
                        for k in ROWS)
    for r in rows:
        print(f"{r['seed']:>4} {r['steps'] or '-':>6} {r['minutes'] or '-':>5} | {cells(r)} | "
              f"{_p(r['gap_cmd']):>7} {_p(r['noisy_drop_cmd']):>6}")
    if len(rows) > 1:
        s = summarize(rows)
        for name, agg in (("min", s["min"]), ("med", s)):
            print(f"{name:>4} {agg['steps'] or '-':>6} {'':>5} | {cells(agg)} | "
                  f"{_p(agg['gap_cmd']):>7} {_p(agg['noisy_drop_cmd']):>6}")
    print(f"(%; median CD x 10^3; release protocol; {ns.decode} decode; gap cmd = autoencoder "
          "- clean ACC_cmd; noisy- = clean - noisy ACC_cmd)")


def _p(v) -> str:
    return f"{100 * v:.2f}" if isinstance(v, (int, float)) else "-"


def _e3(v) -> str:
    return f"{1000 * v:.1f}" if isinstance(v, (int, float)) else "-"


if __name__ == "__main__":
    main()
