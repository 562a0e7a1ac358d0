"""The autoencoder at an equal wall-clock budget: train, select, score -- one row a config.

    .venv/bin/python benchmarks/equal_budget.py --minutes 30 [--data shared0001] [OVERRIDES...]
    .venv/bin/python benchmarks/equal_budget.py --minutes 10 data.batch_size=64 \\
        +experiment=ours,ours_aug,ablation_rel,ablation_trans,ablation_arcmid,ablation_regr
    .venv/bin/python benchmarks/equal_budget.py --minutes 5.4 --data procedural --seeds 8 \\
        +experiment=main                  # the main job's autoencoder stage, 8 seeds

Runs ``python -m deepcad_lit task=equal_budget budget=MINUTES data=DATA OVERRIDES`` (a Hydra
multirun, ``-m``, when an override lists values with commas), which trains within the budget,
keeps the best checkpoint by the checkpoint callback's monitor (validation ACC_param; with
``select=cd``, the lowest validation CD of its ``select_top_k`` best), tests it,
and scores the test ids through ``task=evaluate_ae``'s code: ACC_cmd, ACC_param, median / mean
CD and the invalid ratio by the release's protocol (format.md section 5), the strict protocol
beside it, and the ACC on training models (the train-test gap). Prints one row per run with the
steps done, the minutes used, the precision, the step where the validation loss left its early
plateau (``task=equal_budget``'s ``plateau_end_step``: the first validation at least 10% below
the one at step 50; "none" if it never did) and the machine; a multirun is also collected by
``task=collect`` into the paper's Table 2 layout. The last line is one JSON object: a single
run's figures (``acc_cmd``, ``acc_param``, ``median_cd``, ``invalid_ratio`` as fractions, CD
unscaled, ``steps``, ``minutes``, ``precision``, ``plateau_end_step``, ``cpu``, ...; over all
test models, an invalid one as infinite: ``cd_median_all_x1e3``, null when half or more are
invalid, and ``close_share``, the share within CD 20 x 10^-3; the time to quality:
``minutes_to_val_acc_cmd_95`` and ``minutes_to_val_acc_param_80``, the training's wall-clock
minutes at the first validation with ACC_cmd >= 95% / ACC_param >= 80%, null where none
reached it), or for a multirun ``{"runs": [...], "cpu": ..., "minutes": ...}``.

Seeds (``--seeds K``): K runs of one configuration, ``seed=0`` .. ``K-1``, each in
``OUT/seed_<i>``. By default one after another, each with torch's own threads (what the main
job uses: what a user gets); ``--side-by-side`` runs two at once, each on one thread
(``OMP_NUM_THREADS=1``, ``threads=1``, ``eval_workers=1``; the data is prepared once before):
twice the runs an hour, for ranking levers, not for figures a user gets. ``--busy 6,7`` runs
those seeds while another process keeps one core busy (a user's machine often is; sequential
runs only). Prints each seed's row, the min / median / max of each figure, and each seed's
plateau; the last JSON line is the multirun's (``runs``, ``cpu``, ``minutes``) plus
``min_acc_cmd``, ``median_acc_cmd``, ``min_acc_param``, ``median_acc_param``,
``median_cd_median_all_x1e3``, ``median_close_share``, ``median_minutes_to_val_acc_cmd_95``,
``median_minutes_to_val_acc_param_80`` (a seed's null counts as infinite in these medians:
null when half or more seeds never reached it, or had half or more invalid),
``plateau_at_end`` (the seeds whose plateau never ended, or whose run never reached the
reference validation), ``precision``, ``mode``, ``stats`` (min / median / max of every figure)
and ``failed`` (seeds with no result).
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
SEQUENTIAL, SIDE_BY_SIDE = "sequential", "side-by-side"
#: the figures summarised over seeds: (name, the row's key, the key inside it or None)
FIGURES = (("acc_cmd", "acc_cmd", None), ("acc_param", "acc_param", None),
           ("median_cd", "median_cd", None), ("mean_cd", "mean_cd", None),
           ("invalid_ratio", "invalid_ratio", None),
           ("cd_median_all_x1e3", "cd_median_all_x1e3", None),
           ("close_share", "close_share", None),
           ("minutes_to_val_acc_cmd_95", "minutes_to_val_acc_cmd_95", None),
           ("minutes_to_val_acc_param_80", "minutes_to_val_acc_param_80", None),
           ("strict_acc_cmd", "strict", "acc_cmd"), ("strict_acc_param", "strict", "acc_param"),
           ("strict_invalid_ratio", "strict", "invalid_ratio"),
           ("train_acc_cmd", "train", "acc_cmd"), ("train_acc_param", "train", "acc_param"),
           ("steps", "steps", None), ("minutes", "minutes", None),
           # select=cd: the checkpoint the monitor would have kept, scored on the same run
           ("monitor_acc_cmd", "monitor_best", "acc_cmd"),
           ("monitor_acc_param", "monitor_best", "acc_param"),
           ("monitor_median_cd", "monitor_best", "median_cd"),
           ("monitor_cd_median_all_x1e3", "monitor_best", "cd_median_all_x1e3"),
           ("monitor_close_share", "monitor_best", "close_share"),
           ("monitor_invalid_ratio", "monitor_best", "invalid_ratio"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--out", default=None,
                        help="run folder (default: logs/equal_budget/<time>)")
    parser.add_argument("--seeds", type=int, default=None,
                        help="K runs of one configuration, seed=0..K-1 (OUT/seed_<i>)")
    parser.add_argument("--side-by-side", action="store_true",
                        help="with --seeds: two one-thread runs at once (ranking levers only)")
    parser.add_argument("--busy", default="",
                        help="with --seeds: these seeds (comma list) run while another "
                             "process keeps one core busy")
    parser.add_argument("--prepare", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the run")
    ns = parser.parse_args()
    if ns.prepare:                       # the data, once, before side-by-side runs
        prepare_data(ns.data, ns.overrides)
        return
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    out = Path(ns.out or ROOT / "logs" / "equal_budget" / stamp).resolve()
    if ns.seeds is not None:
        sys.exit(run_seeds(ns, out))
    if ns.side_by_side or ns.busy:
        parser.error("--side-by-side and --busy go with --seeds K")
    multirun = _multirun(ns.overrides)
    cmd = [sys.executable, "-m", "deepcad_lit", *(["-m"] if multirun else []),
           *_run_args(ns), f"hydra.sweep.dir={out}" if multirun else f"hydra.run.dir={out}"]
    print("$ " + " ".join(cmd), flush=True)
    proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    rows = read_rows(out)
    if not rows:
        sys.exit(f"no equal_budget.json under {out} (exit code {proc.returncode})")
    cpu = print_rows(rows, ns)
    if multirun:
        collect(out)
        print(json.dumps({"runs": [_flat(r) for r in rows], "cpu": cpu, "minutes": ns.minutes}))
    else:
        print(json.dumps({**_flat(rows[0]), "cpu": cpu}))
    sys.exit(proc.returncode)


# --- seeds -------------------------------------------------------------------------------

def run_seeds(ns: argparse.Namespace, out: Path) -> int:
    """Run seeds 0..K-1 (module doc), print their rows and summary; the exit code."""
    k = int(ns.seeds)
    if k < 1:
        sys.exit("--seeds K needs K >= 1")
    if _multirun(ns.overrides):
        sys.exit("--seeds runs one configuration: no comma lists in the overrides "
                 "(one benchmark a configuration)")
    if any(o.lstrip("+~").split("=", 1)[0] in ("seed", "hydra.run.dir", "hydra.sweep.dir")
           for o in ns.overrides):
        sys.exit("--seeds sets seed= and the run folders itself (OUT/seed_<i>)")
    busy = {int(s) for s in ns.busy.split(",") if s.strip()}
    if busy and ns.side_by_side:
        sys.exit("--busy is for runs one after another (two side-by-side runs fill the cores)")
    if busy - set(range(k)):
        sys.exit(f"--busy names seeds outside 0..{k - 1}: {sorted(busy - set(range(k)))}")
    mode = SIDE_BY_SIDE if ns.side_by_side else SEQUENTIAL
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    extra: list[str] = []
    if mode == SIDE_BY_SIDE:
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        extra = ["threads=1"]
        if not any(o.split("=", 1)[0] == "eval_workers" for o in ns.overrides):
            extra.append("eval_workers=1")
        # one run would make the data while the other reads it: make it first
        prep = [sys.executable, str(Path(__file__).resolve()), "--prepare",
                "--data", ns.data, *ns.overrides]
        print("$ " + " ".join(prep), flush=True)
        if subprocess.run(prep, cwd=ROOT, env=env).returncode != 0:
            sys.exit("could not prepare the data")
    print(f"{k} seeds, {mode}" + (f"; seeds {sorted(busy)} with one core kept busy"
                                  if busy else ""), flush=True)

    def command(seed: int) -> list[str]:
        return [sys.executable, "-m", "deepcad_lit", *_run_args(ns), *extra, f"seed={seed}",
                f"hydra.run.dir={out / f'seed_{seed}'}"]

    codes: dict[int, int] = {}
    if mode == SEQUENTIAL:
        for seed in range(k):
            cmd = command(seed)
            print(f"$ {' '.join(cmd)}" + ("   (one core kept busy)" if seed in busy else ""),
                  flush=True)
            hog = (subprocess.Popen([sys.executable, "-c", "while True: pass"])
                   if seed in busy else None)
            try:
                codes[seed] = subprocess.run(cmd, cwd=ROOT, env=env).returncode
            finally:
                if hog is not None:
                    hog.terminate()
                    hog.wait()
    else:
        codes = _two_at_once({seed: command(seed) for seed in range(k)}, out, env)
    rows = {r.get("seed"): r for r in read_rows(out)}
    rows = [rows[s] for s in range(k) if s in rows]
    for r in rows:
        r["busy_core"] = r.get("seed") in busy
    failed = [s for s in range(k) if s not in {r.get("seed") for r in rows}]
    if not rows:
        print(f"no equal_budget.json under {out} (exit codes {codes})", file=sys.stderr)
        return 1
    cpu = print_rows(rows, ns, seeds=True)
    summary = summarize(rows)
    print_summary(summary, rows, mode, failed)
    collect(out)
    print(json.dumps({"runs": [_flat(r) for r in rows], "cpu": cpu, "minutes": ns.minutes,
                      "data": ns.data, "overrides": ns.overrides, "seeds": k, "mode": mode,
                      "busy_core_seeds": sorted(busy), "failed": failed, **summary}))
    return 1 if failed or any(codes.values()) else 0


def _two_at_once(commands: dict[int, list[str]], out: Path, env: dict) -> dict[int, int]:
    """Run ``commands`` (seed -> command) two at a time, each one's output in
    ``OUT/seed_<i>.log``; their exit codes."""
    waiting, running, codes = list(commands), {}, {}
    while waiting or running:
        while waiting and len(running) < 2:
            seed = waiting.pop(0)
            log = open(out / f"seed_{seed}.log", "w", encoding="utf-8")
            print(f"$ {' '.join(commands[seed])}   (output: {log.name})", flush=True)
            running[seed] = (subprocess.Popen(commands[seed], cwd=ROOT, env=env, stdout=log,
                                              stderr=subprocess.STDOUT), log)
        time.sleep(1.0)
        for seed, (proc, log) in list(running.items()):
            if proc.poll() is not None:
                log.close()
                codes[seed] = proc.returncode
                del running[seed]
                print(f"seed {seed} finished (exit code {proc.returncode})", flush=True)
    return codes


def compose_config(overrides: list[str]):
    """The config ``python -m deepcad_lit OVERRIDES`` runs, composed in this process (Hydra's
    runtime config set, the project root as the working directory: what the runs resolve)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    os.chdir(ROOT)                       # hydra:runtime.cwd, as the runs see it
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg


def prepare_data(data: str, overrides: list[str]) -> None:
    """Make the run's data as its DataModule does on first use (procedural data, a
    conversion), composed from the same config group and overrides."""
    import hydra

    cfg = compose_config(["task=equal_budget", f"data={data}", *overrides])
    hydra.utils.instantiate(cfg.data).prepare_data()


def _value(row: dict, key: str, inner: str | None):
    v = row.get(key)
    if inner is not None:
        v = (v or {}).get(inner)
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


#: figures whose null in a row is a result, not a gap: "never reached" (the time to
#: quality) or "half or more invalid" (the median CD over all models); over the seeds such a
#: null counts as +infinite. The value: which rows measured the figure at all.
NEVER_FIGURES = {
    "cd_median_all_x1e3": lambda r: "cd_median_all_x1e3" in r,
    "monitor_cd_median_all_x1e3": lambda r: "cd_median_all_x1e3" in (r.get("monitor_best")
                                                                     or {}),
    "minutes_to_val_acc_cmd_95": lambda r: bool((r.get("time_to_quality") or {}).get(
        "timed_validations")),
    "minutes_to_val_acc_param_80": lambda r: bool((r.get("time_to_quality") or {}).get(
        "timed_validations")),
}


def never_stats(values: list[float | None]) -> dict[str, Any] | None:
    """min / median / max over seeds of a figure where None means infinite (never reached,
    half or more invalid): the median counts each None as +inf, as
    :func:`deepcad_lit.metrics.functional.median_all` does, so it is None when half or more
    seeds have None; ``max`` is None where any has; ``min`` is over the others; ``n``: the
    seeds with a value, ``never``: those with None. None for no seeds."""
    import torch

    from deepcad_lit.metrics.functional import median_all

    if not values:
        return None
    finite = [v for v in values if v is not None]
    median = float(median_all(torch.tensor([float("nan") if v is None else float(v)
                                            for v in values], dtype=torch.float64)))
    return {"min": min(finite) if finite else None,
            "median": median if median != float("inf") else None,
            "max": max(finite) if len(finite) == len(values) else None,
            "n": len(finite), "never": len(values) - len(finite)}


def summarize(rows: list[dict]) -> dict[str, Any]:
    """The seeds' summary (the JSON line's keys): ``stats`` {figure: {min, median, max, n}}
    over the rows that have it (:data:`NEVER_FIGURES`: over the rows that measured it, a null
    as infinite, :func:`never_stats`), the headline ``min_`` / ``median_`` ACC, the
    ``median_`` of the figures over all test models and of the time to quality,
    ``plateau_at_end`` (rows with no ``plateau_end_step``), ``plateau_end_steps`` and
    ``precision`` (one value, or the list where the seeds differ)."""
    stats = {}
    for name, key, inner in FIGURES:
        if name in NEVER_FIGURES:
            stats[name] = never_stats([_value(r, key, inner) for r in rows
                                       if NEVER_FIGURES[name](r)])
            continue
        values = [v for v in (_value(r, key, inner) for r in rows) if v is not None]
        stats[name] = ({"min": min(values), "median": statistics.median(values),
                        "max": max(values), "n": len(values)} if values else None)

    def pick(name: str, which: str):
        return stats[name][which] if stats[name] else None

    precisions = sorted({str(r.get("precision")) for r in rows})
    return {"min_acc_cmd": pick("acc_cmd", "min"), "median_acc_cmd": pick("acc_cmd", "median"),
            "max_acc_cmd": pick("acc_cmd", "max"),
            "min_acc_param": pick("acc_param", "min"),
            "median_acc_param": pick("acc_param", "median"),
            "max_acc_param": pick("acc_param", "max"),
            "median_cd_median_all_x1e3": pick("cd_median_all_x1e3", "median"),
            "median_close_share": pick("close_share", "median"),
            "median_minutes_to_val_acc_cmd_95": pick("minutes_to_val_acc_cmd_95", "median"),
            "median_minutes_to_val_acc_param_80": pick("minutes_to_val_acc_param_80",
                                                       "median"),
            "plateau_at_end": sum(r.get("plateau_end_step") is None for r in rows),
            "plateau_end_steps": {str(r.get("seed")): r.get("plateau_end_step") for r in rows},
            "precision": precisions[0] if len(precisions) == 1 else precisions,
            "stats": stats}


def print_summary(summary: dict, rows: list[dict], mode: str, failed: list[int]) -> None:
    threads = sorted({r["machine"].get("threads") for r in rows})
    print(f"\n{len(rows)} seeds ({mode}; torch threads {', '.join(map(str, threads))}; "
          f"precision {summary['precision']})" + (f"; no result from seeds {failed}"
                                                   if failed else ""))
    print(f"{'figure':<30} {'min':>8} {'median':>8} {'max':>8}")
    for name, s in summary["stats"].items():
        if not s:
            continue
        fmt = (_e3 if name.endswith("_cd") else
               (lambda v: f"{v:.0f}") if name == "steps" else
               (lambda v: f"{v:.2f}") if name == "minutes" or name.endswith("_x1e3")
               or name.startswith("minutes_to_") else
               (lambda v: _p(v).strip()))
        unit = (" e3" if name.endswith("_cd") else
                "" if name in ("steps", "minutes") or name.endswith("_x1e3")
                or name.startswith("minutes_to_") else " %")
        never = "never" if name.startswith("minutes_to_") else "-"

        def cell(v):
            return never if v is None else fmt(v)
        note = (f"   ({s['n']} of {len(rows)} seeds have it"
                + (f"; {s['never']} {'never reached it' if never == 'never' else 'half invalid'}"
                   if s.get("never") else "") + ")") if s["n"] < len(rows) else ""
        print(f"{name + unit:<30} {cell(s['min']):>8} {cell(s['median']):>8} "
              f"{cell(s['max']):>8}" + note)
    for r in rows:
        p = r.get("plateau") or {}
        ref = (f"val loss {p['reference_loss']:.3f} at step {p['reference_step']}"
               if p.get("reference_step") is not None else "no validation at step >= 50")
        end = (f"left at step {p['end_step']} ({p['end_loss']:.3f})"
               if p.get("end_step") is not None else "never left")
        print(f"seed {r.get('seed')}: plateau {end}; {ref}; lowest "
              f"{_f3(p.get('min_loss'))} of {p.get('validations', 0)} validations"
              + ("; one core kept busy" if r.get("busy_core") else ""))
    print(f"plateau at the end: {summary['plateau_at_end']} of {len(rows)} seeds")


# --- rows --------------------------------------------------------------------------------

def _multirun(overrides: list[str]) -> bool:
    return any("," in o.split("=", 1)[-1] for o in overrides if "=" in o)


def _run_args(ns: argparse.Namespace) -> list[str]:
    return ["task=equal_budget", f"budget={ns.minutes:g}", f"data={ns.data}", *ns.overrides]


def read_rows(out: Path) -> list[dict]:
    rows = []
    for path in sorted(out.rglob("equal_budget.json")):
        with open(path, encoding="utf-8") as f:
            rows.append({"run": str(path.parent), **json.load(f)})
    return rows


def collect(out: Path) -> None:
    subprocess.run([sys.executable, "-m", "deepcad_lit", "task=collect", f"runs={out}",
                    f"hydra.run.dir={out}/collect"], cwd=ROOT)


def print_rows(rows: list[dict], ns: argparse.Namespace, seeds: bool = False) -> str:
    """One line per run (``seeds``: named by its seed first); returns the CPU's name."""
    cpu = rows[0]["machine"]["cpu"]
    print(f"\nmachine: {cpu}, {rows[0]['machine']['cores']} cores, torch "
          f"{rows[0]['machine']['torch']}; budget {ns.minutes:g} min; data {ns.data}")
    print(f"{'run':<42} {'steps':>6} {'min':>5} {'prec':>10} {'plateau':>7} | release protocol: "
          f"{'cmd':>6} {'param':>6} {'medCD e3':>8} {'meanCD e3':>9} {'inv %':>6} "
          f"{'allCD e3':>8} {'close %':>7} | strict: "
          f"{'cmd':>6} {'param':>6} {'inv %':>6} | train: {'cmd':>6} {'param':>6} | "
          f"minutes to val {'cmd95':>5} {'par80':>5}")
    for r in rows:
        name = " ".join(o for o in r.get("overrides", []) if not o.startswith(
            ("budget=", "data=", "task=", "seed=", "threads=", "eval_workers=")))
        if seeds:
            name = f"seed {r.get('seed')}{' busy-core' if r.get('busy_core') else ''} {name}"
        s, t = r.get("strict") or {}, r.get("train") or {}
        plateau = r.get("plateau_end_step")
        print(f"{(name or r['method'] or '-')[:42]:<42} {r['steps']:>6} {r['minutes']:>5.1f} "
              f"{str(r.get('precision', '-')):>10} "
              f"{'none' if plateau is None else plateau:>7} | "
              f"{'':>17} {_p(r['acc_cmd'])} {_p(r['acc_param'])} {_e3(r['median_cd']):>8} "
              f"{_e3(r['mean_cd']):>9} {_p(r['invalid_ratio'])} "
              f"{_f2(r.get('cd_median_all_x1e3')):>8} {_p(r.get('close_share')):>7} | "
              f"{'':>7} {_p(s.get('acc_cmd'))} "
              f"{_p(s.get('acc_param'))} {_p(s.get('invalid_ratio'))} | {'':>6} "
              f"{_p(t.get('acc_cmd'))} {_p(t.get('acc_param'))} | {'':>14} "
              f"{_minutes(r, 'minutes_to_val_acc_cmd_95'):>5} "
              f"{_minutes(r, 'minutes_to_val_acc_param_80'):>5}")
    return cpu


def _flat(r: dict) -> dict:
    keys = ("acc_cmd", "acc_param", "median_cd", "mean_cd", "invalid_ratio",
            "cd_median_all_x1e3", "close_share", "minutes_to_val_acc_cmd_95",
            "minutes_to_val_acc_param_80", "steps",
            "minutes", "budget", "method", "overrides", "run", "train_test_gap_acc_cmd",
            "train_test_gap_acc_param", "seed", "precision", "plateau_end_step", "busy_core",
            "selected_by")
    out = {k: r.get(k) for k in keys}
    out["strict"] = r.get("strict")
    out["train"] = r.get("train")
    out["lightning_test"] = r.get("lightning_test")
    out["plateau"] = r.get("plateau")
    out["time_to_quality"] = r.get("time_to_quality")
    out["threads"] = (r.get("machine") or {}).get("threads")
    return out


def _p(v) -> str:
    return f"{100 * v:6.2f}" if isinstance(v, (int, float)) else f"{'-':>6}"


def _e3(v) -> str:
    return f"{1000 * v:.2f}" if isinstance(v, (int, float)) else "-"


def _f3(v) -> str:
    return f"{v:.3f}" if isinstance(v, (int, float)) else "-"


def _f2(v) -> str:
    return f"{v:.2f}" if isinstance(v, (int, float)) else "-"


def _minutes(row: dict, key: str) -> str:
    """A time to quality: its minutes, "never" where the run measured it and never got
    there, "-" where the run has no timed validation curve."""
    v = row.get(key)
    if isinstance(v, (int, float)):
        return f"{v:.2f}"
    return "never" if NEVER_FIGURES[key](row) else "-"


if __name__ == "__main__":
    main()
