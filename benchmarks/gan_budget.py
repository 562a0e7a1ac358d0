"""The latent GAN's levers at an equal wall-clock budget over seeds: train, draw, score.

    .venv/bin/python benchmarks/gan_budget.py --ae AE.ckpt --minutes 1.35 --seeds 3 \\
        [--data procedural] [--out DIR] [--n-generated 200] [--n-reference 100] [--repeats 1] \\
        --row 'paper:' --row 'release: model=latent_gan_release' --row 'lr 1e-3: model.lr=1e-3' \\
        [--eval KEY=VALUE ...] [OVERRIDES...]

A row is ``NAME: OVERRIDES``: its name is the free text before the first ``:``, its overrides
of ``task=train_lgan`` the text after it split on whitespace (``'paper:'``: none, the task's
own ``model=latent_gan``, the paper's reading, which the main job's GAN stage trains). No
``--row``: one row, ``paper:``. The issue-26 levers: ``model=latent_gan_release`` (the release's
network), ``lgan_batch_size=N``, ``model.n_critic=N``, ``model.lr=X``, the width
``model.generator.d_hidden=N model.critic.d_hidden=N``, the latents it learns from
``latents=train+pool latents_pool=16384`` (the stream pool's too; their cache is made by the
row's first training, before its fit: in that seed's ``train_wall_s``, not in its budget's
minutes; ``--data`` needs a pool: ``procedural``). A row may not set what the benchmark
sets (``seed``, ``budget``, ``ae_ckpt``, ``data``, ``task``, ``hydra.*``).

For each row, for seed ``0`` .. ``K-1``, one after another (each with torch's own threads, as
the main job):

1. ``python -m deepcad_lit task=train_lgan ae_ckpt=AE budget=MINUTES seed=S data=DATA
   OVERRIDES ROW`` into ``OUT/<row>/seed_<S>/train``: the GAN trained within the budget.
   The budget's clock (``callbacks.time_budget``) starts when the fit does, so the data and
   the autoencoder's latents of the train split (``task=encode``'s cache beside the checkpoint)
   are outside it; the cache is also made once before the first training, by
   ``task=encode ckpt=AE data=DATA OVERRIDES``, so no seed's wall time holds the encoding.
2. ``python -m deepcad_lit task=evaluate_gen ckpt=<its lgan.ckpt> seed=S data=DATA
   n_generated=N n_reference=M repeats=R OVERRIDES EVAL`` into ``OUT/<row>/seed_<S>/evaluate``:
   COV, MMD, JSD, novelty, uniqueness and the valid share by the release's protocol with the
   strict one beside it, read from its ``metrics.json`` (seed S draws the GAN's shapes and the
   subsets: two rows' seed S share their reference subset). The first evaluation of a script
   run that has no ``OUT/baselines.json`` yet also scores ``baselines=true`` -- (a) uniform z
   decoded by the autoencoder, (b) training models -- which do not depend on the GAN; they are
   kept in ``OUT/baselines.json`` (with the seed that drew them).

``OVERRIDES`` (positional) go to every run, training and evaluation (the data's root, paths,
``logger=none``); ``--eval KEY=VALUE`` only to the evaluations (``n_points``, ``workers``,
``cache_dir``). Each subprocess's output is in its folder's ``train.log`` / ``evaluate.log``.

Results and resuming: a seed's figures are written atomically to
``OUT/<row>/seed_<S>/result.json`` when it is scored (``<row>``: the name in lower case, runs of
other characters than letters and digits as ``_``). A rerun with the same ``--out`` skips
the seeds that have one, and a seed whose training finished (``trained.json``) is only
evaluated; a result made with another configuration (budget, autoencoder, data, overrides,
evaluation) stops the script rather than mix in. A seed that fails (a nonzero exit) gets
``OUT/<row>/seed_<S>/error.json`` (the stage, the exit code, the log's last lines) and does
not stop the others; a rerun tries it again.

A seed's figures (the JSON line's ``seeds``): ``iterations`` (generator steps, each after
``model.n_critic`` critic steps) and ``critic_steps``, ``minutes`` (the fit's own clock, the
budget's, from the checkpoint's ``TimeBudget`` state), ``cov_pct`` (COV in %), ``mmd_x1e2``,
``jsd_x1e2`` (x 10^2: Table 3's units), ``novelty``, ``uniqueness``, ``valid_share``,
``valid_share_strict`` (fractions), ``generated_sampled``, ``train_wall_s`` /
``evaluate_wall_s`` (the subprocesses' wall seconds), ``seed``, ``run``; a figure that could
not be measured (COV when no generated shape built) is null. Per row: the ``min``, ``median``
and ``max`` of each figure over the seeds that have it.

Prints a line per seed as it ends, then a markdown table of the rows (medians; COV and the
valid share also as their minimum over the seeds) with the baselines under them, and the
CPU; the last line is one JSON object: ``{"rows": {name: {"overrides", "seeds": [...],
"median": {...}, "min": {...}, "max": {...}, "failed": [...]}}, "baselines": {name:
{figures}}, "cpu", "cores", "minutes", "ae", "data", "overrides", "eval", "n_generated",
"n_reference", "repeats", "seeds", "out"}``. The exit code is 1 when a seed failed.

The main job's GAN stage is ``task=train_lgan`` within ``budget x shares.gan`` = 9 x 0.15 =
1.35 minutes on its autoencoder (``tasks/main.py`` ``train_and_generate``): ``--minutes 1.35
--data procedural data.root=<that run's data>`` with ``--ae`` its checkpoint measures the same
stage.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: keys a row may not set: the benchmark sets them (or the budget would not be equal)
RESERVED = ("seed", "budget", "ae_ckpt", "data", "task", "hydra")
#: a seed's figures, summarised over the seeds
FIGURES = ("iterations", "critic_steps", "minutes", "cov_pct", "mmd_x1e2", "jsd_x1e2",
           "novelty", "uniqueness", "valid_share", "valid_share_strict", "generated_sampled",
           "train_wall_s", "evaluate_wall_s")
#: a seed's figures from task=evaluate_gen's metrics.json (its keys, its units)
SCORES = ("cov_pct", "mmd_x1e2", "jsd_x1e2", "novelty", "uniqueness", "valid_share",
          "valid_share_strict", "generated_sampled")
BASELINES_NAME = "baselines.json"
TAIL_LINES = 25


# --- rows ----------------------------------------------------------------------------------

def parse_row(text: str) -> tuple[str, list[str]]:
    """``'NAME: OVERRIDES'`` -> (NAME, [override, ...]); the overrides split on whitespace.

    >>> parse_row('lr 1e-3: model.lr=1e-3')
    ('lr 1e-3', ['model.lr=1e-3'])
    >>> parse_row('paper:')
    ('paper', [])
    """
    if ":" not in text:
        raise ValueError(f"--row {text!r}: write it as 'NAME: OVERRIDES' (a row of the "
                         "task's own settings: 'NAME:')")
    name, rest = text.split(":", 1)
    name, overrides = name.strip(), rest.split()
    if not name:
        raise ValueError(f"--row {text!r}: the row has no name before ':'")
    for o in overrides:
        key = o.lstrip("+~").split("=", 1)[0]
        if "=" not in o:
            raise ValueError(f"--row {text!r}: {o!r} is no KEY=VALUE override")
        if key.split(".", 1)[0] in RESERVED:
            raise ValueError(f"--row {text!r}: {key} is set by the benchmark ({', '.join(RESERVED)}"
                             " are; --data and --minutes are the same for every row)")
    return name, overrides


def slug(name: str) -> str:
    """The row's folder name: lower case, runs of other characters than letters and digits as
    ``_``.

    >>> slug('lr 1e-3')
    'lr_1e_3'
    """
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") or "row"


def parse_rows(texts: list[str]) -> dict[str, list[str]]:
    """The rows in order, name -> overrides; names and their folders must be unique."""
    rows: dict[str, list[str]] = {}
    folders: dict[str, str] = {}
    for text in texts or ["paper:"]:
        name, overrides = parse_row(text)
        if name in rows or slug(name) in folders:
            raise ValueError(f"--row {text!r}: another row is named {name!r} "
                             f"(or has its folder {slug(name)!r})")
        rows[name], folders[slug(name)] = overrides, name
    return rows


# --- runs ----------------------------------------------------------------------------------

def run_logged(cmd: list[str], log: Path) -> tuple[int, float]:
    """Run ``cmd`` in the project root, its output into ``log``; (exit code, wall seconds)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    print("$ " + " ".join(cmd) + f"   (output: {log})", flush=True)
    t0 = time.perf_counter()
    with open(log, "w", encoding="utf-8") as f:
        code = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
    return code, time.perf_counter() - t0


def tail(log: Path, n: int = TAIL_LINES) -> str:
    try:
        return "\n".join(log.read_text(encoding="utf-8", errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def write_json(path: Path, data: dict) -> None:
    from deepcad_lit.cad.atomic import write_text
    write_text(path, json.dumps(data, indent=2, default=str))


def read_json(path: Path) -> dict | None:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def fit_minutes(ckpt: Path) -> float | None:
    """The fit's minutes by the budget's own clock (``TimeBudget``'s state in ``ckpt``)."""
    import torch
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
    except Exception:                  # noqa: BLE001  (a figure missing, not a failure)
        return None
    for key, value in (state.get("callbacks") or {}).items():
        if str(key).startswith("TimeBudget") and isinstance(value, dict):
            elapsed = value.get("elapsed")
            return float(elapsed) / 60.0 if isinstance(elapsed, (int, float)) else None
    return None


def _number(v: Any) -> float | int | None:
    """A figure as JSON keeps it: a finite number, else None (nan: not measured)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return v if math.isfinite(v) else None


def scores(summary: dict) -> dict[str, Any]:
    """The figures of one evaluate_gen method's summary."""
    return {k: _number(summary.get(k)) for k in SCORES}


class Benchmark:
    """One script run: its settings, the rows' folders, the baselines' state."""

    def __init__(self, ns: argparse.Namespace, rows: dict[str, list[str]], out: Path):
        self.ns, self.rows, self.out = ns, rows, out
        self.ae = str(Path(ns.ae).resolve())
        self.encoded = False
        self.baselines = (read_json(out / BASELINES_NAME) or {}).get("methods")

    def config(self, row: str) -> dict[str, Any]:
        """What a seed's result depends on (a resumed result must match it)."""
        ns = self.ns
        return {"ae": self.ae, "minutes": ns.minutes, "data": ns.data,
                "overrides": list(ns.overrides), "row": self.rows[row],
                "n_generated": ns.n_generated, "n_reference": ns.n_reference,
                "repeats": ns.repeats, "eval": list(ns.eval)}

    def common(self) -> list[str]:
        return [f"data={self.ns.data}", *self.ns.overrides]

    def encode(self) -> None:
        """The autoencoder's train latents, once, before the first training (outside every
        budget and every seed's wall time)."""
        if self.encoded:
            return
        self.encoded = True
        log = self.out / "encode.log"
        code, seconds = run_logged([sys.executable, "-m", "deepcad_lit", "task=encode",
                                    f"ckpt={self.ae}", *self.common(),
                                    f"hydra.run.dir={self.out / 'encode'}"], log)
        if code != 0:            # each training tries again and records its own error
            print(f"task=encode failed (exit code {code}):\n{tail(log)}", flush=True)
        else:
            print(f"latents ready ({seconds:.0f} s)", flush=True)

    def train(self, row: str, seed: int, folder: Path) -> dict[str, Any]:
        """Train one seed (or take its finished training); its trained.json, or an error."""
        config = self.config(row)
        done = read_json(folder / "trained.json")
        if done is not None and done.get("config") == config:
            print(f"{row} seed {seed}: trained before ({done['iterations']} iterations)",
                  flush=True)
            return done
        self.encode()
        run = folder / "train"
        shutil.rmtree(run, ignore_errors=True)            # a killed attempt's leftovers
        code, seconds = run_logged(
            [sys.executable, "-m", "deepcad_lit", "task=train_lgan", f"ae_ckpt={self.ae}",
             f"budget={self.ns.minutes:g}", f"seed={seed}", *self.common(), *self.rows[row],
             f"hydra.run.dir={run}"], folder / "train.log")
        metrics = read_json(run / "metrics.json")
        if code != 0 or metrics is None:
            return {"error": {"stage": "train", "returncode": code,
                              "tail": tail(folder / "train.log"), "log": str(folder / "train.log")}}
        ckpt = Path(metrics["checkpoint"])
        done = {"config": config, "checkpoint": str(ckpt),
                "iterations": int(metrics["iterations"]),
                "critic_steps": int(metrics["critic_steps"]), "minutes": fit_minutes(ckpt),
                "task_seconds": metrics.get("seconds"), "train_wall_s": seconds,
                "losses": metrics.get("metrics")}
        write_json(folder / "trained.json", done)
        return done

    def evaluate(self, row: str, seed: int, folder: Path, ckpt: str
                 ) -> tuple[dict[str, Any] | None, float, dict[str, Any] | None]:
        """Score one seed's GAN: (its metrics.json, wall seconds, error)."""
        ns = self.ns
        baselines = self.baselines is None
        run = folder / "evaluate"
        shutil.rmtree(run, ignore_errors=True)
        log = folder / "evaluate.log"
        code, seconds = run_logged(
            [sys.executable, "-m", "deepcad_lit", "task=evaluate_gen", f"ckpt={ckpt}",
             f"seed={seed}", *self.common(), f"n_generated={ns.n_generated}",
             f"n_reference={ns.n_reference}", f"repeats={ns.repeats}",
             f"baselines={str(baselines).lower()}", *ns.eval, f"hydra.run.dir={run}"], log)
        metrics = read_json(run / "metrics.json")
        if code != 0 or metrics is None:
            return None, seconds, {"stage": "evaluate", "returncode": code, "tail": tail(log),
                                   "log": str(log)}
        if baselines:
            main = metrics.get("method")
            self.baselines = {m: scores(s) for m, s in metrics.get("methods", {}).items()
                              if m != main}
            write_json(self.out / BASELINES_NAME,
                       {"methods": self.baselines, "seed": seed, "from": str(run),
                        "config": {k: v for k, v in self.config(row).items() if k != "row"}})
        return metrics, seconds, None

    def seed(self, row: str, seed: int) -> dict[str, Any]:
        """One seed of one row: its result (resumed, or trained and scored), or its error."""
        folder = self.out / slug(row) / f"seed_{seed}"
        result = read_json(folder / "result.json")
        if result is not None:
            if result.get("config") != self.config(row):
                sys.exit(f"{folder / 'result.json'} was made with another configuration "
                         f"({result.get('config')}, not {self.config(row)}): use another --out")
            print(f"{row} seed {seed}: done before ({folder / 'result.json'})", flush=True)
            return result
        (folder / "error.json").unlink(missing_ok=True)          # a failed seed is retried
        trained = self.train(row, seed, folder)
        error = trained.get("error")
        metrics = evaluate_wall = None
        if error is None:
            metrics, evaluate_wall, error = self.evaluate(row, seed, folder,
                                                          trained["checkpoint"])
        if error is not None:
            error = {"seed": seed, **error}
            write_json(folder / "error.json", error)
            print(f"{row} seed {seed}: FAILED in {error['stage']} (exit code "
                  f"{error['returncode']}):\n{error['tail']}", flush=True)
            return {"error": error}
        result = {"seed": seed, "iterations": trained["iterations"],
                  "critic_steps": trained["critic_steps"], "minutes": trained["minutes"],
                  **scores(metrics), "train_wall_s": trained["train_wall_s"],
                  "evaluate_wall_s": evaluate_wall, "run": str(folder),
                  "checkpoint": trained["checkpoint"], "config": self.config(row)}
        write_json(folder / "result.json", result)
        print(f"{row} seed {seed}: {seed_line(result)}", flush=True)
        return result


# --- summary -------------------------------------------------------------------------------

def summarize(seeds: list[dict]) -> dict[str, dict[str, Any]]:
    """{"min": {...}, "median": {...}, "max": {...}, "n": {...}} of each figure over the seeds
    that have it (None where none has)."""
    out: dict[str, dict[str, Any]] = {"min": {}, "median": {}, "max": {}, "n": {}}
    for key in FIGURES:
        values = [s[key] for s in seeds if _number(s.get(key)) is not None]
        out["n"][key] = len(values)
        out["min"][key] = min(values) if values else None
        out["median"][key] = statistics.median(values) if values else None
        out["max"][key] = max(values) if values else None
    return out


def _pct(v: Any, digits: int = 1) -> str:
    return f"{100 * v:.{digits}f}" if _number(v) is not None else "-"


def _f(v: Any, digits: int = 2) -> str:
    return f"{v:.{digits}f}" if _number(v) is not None else "-"


def seed_line(r: dict) -> str:
    return (f"{r['iterations']} iterations in {_f(r['minutes'])} min; COV {_f(r['cov_pct'])} %, "
            f"MMD {_f(r['mmd_x1e2'])}, JSD {_f(r['jsd_x1e2'])} (x10^2); novelty "
            f"{_pct(r['novelty'])} %, unique {_pct(r['uniqueness'])} %, valid "
            f"{_pct(r['valid_share'])} % (strict {_pct(r['valid_share_strict'])} %)")


TABLE_HEADER = ("| row | overrides | seeds | iterations | minutes | COV % (min) | MMD x10^2 | "
                "JSD x10^2 | novelty % | unique % | valid % (min) | valid % strict |")
TABLE_RULE = "|---|---|---|---|---|---|---|---|---|---|---|---|"


def table(rows: dict[str, dict], baselines: dict[str, dict] | None) -> str:
    """The rows' medians (COV and the valid share with their minimum), the baselines under
    them."""
    lines = [TABLE_HEADER, TABLE_RULE]
    for name, row in rows.items():
        m, lo = row["median"], row["min"]
        seeds = f"{len(row['seeds'])}" + (f" ({len(row['failed'])} failed)"
                                          if row["failed"] else "")
        lines.append(
            f"| {name} | {' '.join(row['overrides']) or '-'} | {seeds} | "
            f"{_f(m['iterations'], 0)} | {_f(m['minutes'])} | {_f(m['cov_pct'])} "
            f"({_f(lo['cov_pct'])}) | {_f(m['mmd_x1e2'])} | {_f(m['jsd_x1e2'])} | "
            f"{_pct(m['novelty'])} | {_pct(m['uniqueness'])} | {_pct(m['valid_share'])} "
            f"({_pct(lo['valid_share'])}) | {_pct(m['valid_share_strict'])} |")
    for name, s in (baselines or {}).items():
        lines.append(f"| {name} | - | - | - | - | {_f(s['cov_pct'])} | {_f(s['mmd_x1e2'])} | "
                     f"{_f(s['jsd_x1e2'])} | {_pct(s['novelty'])} | {_pct(s['uniqueness'])} | "
                     f"{_pct(s['valid_share'])} | {_pct(s['valid_share_strict'])} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ae", required=True, help="the autoencoder checkpoint")
    parser.add_argument("--minutes", type=float, default=1.35,
                        help="each training's budget (the main job's GAN stage: 1.35)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 of each row")
    parser.add_argument("--data", default="procedural")
    parser.add_argument("--row", action="append", default=[],
                        help="'NAME: OVERRIDES' of task=train_lgan (repeatable)")
    parser.add_argument("--out", default=None, help="default: logs/gan_budget/<time>")
    parser.add_argument("--n-generated", type=int, default=200)
    parser.add_argument("--n-reference", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--eval", action="append", default=[], metavar="KEY=VALUE",
                        help="an override of the evaluations only (repeatable)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of every run")
    ns = parser.parse_args()
    if ns.seeds < 1:
        parser.error("--seeds K needs K >= 1")
    try:
        rows = parse_rows(ns.row)
    except ValueError as e:
        parser.error(str(e))
    for o in ns.overrides:
        if o.lstrip("+~").split("=", 1)[0].split(".", 1)[0] in ("seed", "budget", "task",
                                                                "hydra", "ae_ckpt", "ckpt"):
            parser.error(f"{o}: the benchmark sets it")
    if not Path(ns.ae).is_file():
        parser.error(f"--ae {ns.ae}: no such file")
    out = Path(ns.out or ROOT / "logs" / "gan_budget" / time.strftime("%Y-%m-%d_%H-%M-%S"))
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    bench = Benchmark(ns, rows, out)
    print(f"{len(rows)} rows x {ns.seeds} seeds at {ns.minutes:g} min each, one after another; "
          f"results in {out}", flush=True)

    results: dict[str, dict[str, Any]] = {}
    for name, overrides in rows.items():
        seeds, failed = [], []
        for seed in range(ns.seeds):
            r = bench.seed(name, seed)
            if "error" in r:
                failed.append(r["error"])
            else:
                seeds.append({k: v for k, v in r.items() if k != "config"})
        results[name] = {"overrides": overrides, "seeds": seeds, **summarize(seeds),
                         "failed": failed}
    if bench.baselines is None:
        print("no baselines: no seed was scored", flush=True)

    from deepcad_lit.machine import cpu_name
    cpu, cores = cpu_name(), os.cpu_count()
    print(f"\nmachine: {cpu}, {cores} cores; budget {ns.minutes:g} min a training; data "
          f"{ns.data} {' '.join(ns.overrides)}; autoencoder {bench.ae}; {ns.n_generated} "
          f"generated against {ns.n_reference} reference shapes, {ns.repeats} repeat(s); "
          "medians over the seeds (COV and valid also their minimum)\n")
    print(table(results, bench.baselines))
    print(json.dumps({"rows": results, "baselines": bench.baselines, "cpu": cpu, "cores": cores,
                      "minutes": ns.minutes, "ae": bench.ae, "data": ns.data,
                      "overrides": ns.overrides, "eval": ns.eval,
                      "n_generated": ns.n_generated, "n_reference": ns.n_reference,
                      "repeats": ns.repeats, "seeds": ns.seeds, "out": str(out)}))
    sys.exit(1 if any(r["failed"] for r in results.values()) else 0)


if __name__ == "__main__":
    main()
