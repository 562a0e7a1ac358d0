"""``task=to_code`` over real data, and whether every script rebuilds its solid.

    .venv/bin/python benchmarks/to_code.py --data DIR [--json-dir DIR] [--workers 2] \\
        [--split-file FILE] [--out RESULT.json]

``--data``: a converted data folder (``task=convert source=.../cad_json/0001 out=DIR``: its
``cad_vec/`` holds the 1,409 vectors of folder 0001). ``--json-dir``: the JSON they were
converted from (default: none): the same ids' JSON are written as scripts too, in their own
units.

1. ``python -m deepcad_lit task=to_code input=DATA out=TMP/vectors workers=W`` in a fresh
   process, timed (total wall time, the task's own median time per model: build + script +
   write, in its workers); then the same over a folder of links to the same ids' JSON files.
2. The reference: each model's ``build_solid`` (the vector as it decodes; the JSON in model
   units), measured (volume, face count, bounding box) in a pool of ``W`` processes.
3. Every script run in a *runner*: a pool of ``W`` fresh Python processes (``python -I``, no
   deepcad_lit imported: a script that imports it fails), each running scripts one after
   another in namespaces of their own (:func:`deepcad_lit.cad.code_check.run_scripts`),
   measured the same way and compared: volume within 1e-6 (relative), the same face count,
   the bounding box within 1e-6 of its diagonal.

Prints the counts (models, solids, scripts, round trips that match) and every exception with
its reason: a model whose solid does not build (and so has no script), a script that fails or
differs; ends with one JSON line (also ``--out``, with the command, commit and CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def reference(item: tuple[str, str, str]) -> tuple[str, dict]:
    """(name, the measures of build_solid's solid, or {"error": reason})."""
    from deepcad_lit.cad.code_check import measure
    from deepcad_lit.cad.errors import CADError
    from deepcad_lit.cad.solid import build_solid

    name, kind, path = item
    try:
        if kind == "json":
            from deepcad_lit.cad.fusion360 import load_cad_json
            model = load_cad_json(path)
        else:
            from deepcad_lit.cad.artifacts import read_vector_file
            model = read_vector_file(path)
        return name, measure(build_solid(model, path))
    except CADError as e:
        return name, {"error": e.reason}
    except Exception as e:
        return name, {"error": f"{type(e).__name__}: {e}"}


def run_to_code(input_: Path, out: Path, workers: int, extra: list[str]) -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "deepcad_lit", "task=to_code", f"input={input_}",
           f"out={out}", f"workers={workers}", "progress=false", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    wall = time.perf_counter() - t0
    return json.loads((out / "report.json").read_text()), wall


def check(label: str, names: list[str], sources: dict[str, tuple[str, str]],
          scripts: dict[str, Path], workers: int) -> dict:
    """Reference, round trip and comparison of one set of models."""
    from deepcad_lit.cad.code_check import compare, differences, run_scripts

    items = [(n, *sources[n]) for n in names]
    with ProcessPoolExecutor(workers) as pool:
        refs = dict(pool.map(reference, items, chunksize=8))
    built = [n for n in names if "error" not in refs[n]]
    no_solid = {n: refs[n]["error"] for n in names if "error" in refs[n]}
    with_script = [n for n in built if n in scripts]
    missing = [n for n in built if n not in scripts]
    extra = [n for n in scripts if n in no_solid]
    t0 = time.perf_counter()
    got = run_scripts([scripts[n] for n in with_script], workers=workers)
    run_wall = time.perf_counter() - t0
    mismatches, worst = {}, {"volume_rel": 0.0, "bbox_rel": 0.0}
    for n, g in zip(with_script, got):
        bad = compare(refs[n], g)
        if bad:
            mismatches[n] = "; ".join(bad)
        elif "error" not in g:
            d = differences(refs[n], g)
            worst = {k: max(worst[k], d[k]) for k in worst}
    times = [g["seconds"] for g in got if "seconds" in g]
    out = {"models": len(names), "solids": len(built), "scripts": len(with_script),
           "round_trip_equal": len(with_script) - len(mismatches),
           "round_trip_different": len(mismatches), "mismatches": mismatches,
           "solid_without_script": missing, "script_without_solid": extra,
           "no_solid": no_solid, "worst_equal": worst,
           "runner_seconds": run_wall,
           "script_run_seconds_median": statistics.median(times) if times else None}
    print(f"{label}: {out['models']} models, {out['solids']} solids, {out['scripts']} "
          f"scripts; round trip equal {out['round_trip_equal']}, different "
          f"{out['round_trip_different']}; largest difference of the equal ones: volume "
          f"{worst['volume_rel']:.1e}, box {worst['bbox_rel']:.1e}")
    for n, reason in sorted(no_solid.items()):
        print(f"  no solid (no script): {n}: {reason}")
    for n, reason in sorted(mismatches.items()):
        print(f"  round trip differs: {n}: {reason}")
    for n in missing:
        print(f"  a solid but no script: {n}")
    for n in extra:
        print(f"  a script but no solid: {n}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a converted data folder (cad_vec/)")
    ap.add_argument("--json-dir", default=None, help="the JSON folder it was converted from")
    ap.add_argument("--split-file", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tmp", default=None, help="where the scripts go (default: a temp dir)")
    ap.add_argument("--out", default=None, help="also write the result JSON here")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from deepcad_lit.machine import cpu_name

    data = Path(args.data).resolve()
    tmp = Path(args.tmp or tempfile.mkdtemp(prefix="to_code-"))
    vec_files = sorted((data / "cad_vec").glob("*/*.h5"))
    ids = [f"{p.parent.name}/{p.stem}" for p in vec_files]
    result: dict = {"data": str(data), "workers": args.workers, "cpu": cpu_name(),
                    "cores": os.cpu_count()}

    # 1. vectors
    extra = [f"split_file={args.split_file}"] if args.split_file else []
    report, wall = run_to_code(data, tmp / "vectors", args.workers, extra)
    scripts = {i: tmp / "vectors" / f"{i}.py" for i in ids
               if (tmp / "vectors" / f"{i}.py").is_file()}
    timing = {"models": report["models"], "scripts_written": report["written"],
              "failed": report["failed"], "total_seconds": wall,
              "task_seconds": report["seconds"],
              "seconds_per_model_median": report["seconds_per_model_median"]}
    jsonl = report.get("jsonl", {})
    print(f"to_code over {len(ids)} vectors, {args.workers} workers, {cpu_name()}: "
          f"{wall:.1f} s in all (the job {report['seconds']:.1f} s), "
          f"{1e3 * report['seconds_per_model_median']:.1f} ms a model (median); "
          f"{jsonl.get('lines')} lines in code.jsonl")
    result["to_code_vectors"] = {**timing, "jsonl": jsonl,
                                 "failures": report["failures"]}
    sources = {i: ("vec", str(p)) for i, p in zip(ids, vec_files)}
    result["round_trip_vectors"] = check("vectors (normalised units)", ids, sources, scripts,
                                         args.workers)

    # 2. the same models' JSON, in their own units
    if args.json_dir:
        links = tmp / "json_in"
        links.mkdir(parents=True, exist_ok=True)
        names = []
        for i in ids:
            src = Path(args.json_dir) / f"{i.split('/')[-1]}.json"
            if not src.is_file():
                src = Path(args.json_dir) / f"{i}.json"
            if src.is_file():
                link = links / src.name
                if not link.exists():
                    link.symlink_to(src.resolve())
                names.append(src.name)
        report, wall = run_to_code(links, tmp / "json", args.workers, [])
        js = {n: tmp / "json" / f"{Path(n).stem}.py" for n in names
              if (tmp / "json" / f"{Path(n).stem}.py").is_file()}
        print(f"to_code over their {len(names)} JSON files: {wall:.1f} s in all, "
              f"{1e3 * report['seconds_per_model_median']:.1f} ms a model (median)")
        result["to_code_json"] = {"models": report["models"], "failed": report["failed"],
                                  "total_seconds": wall,
                                  "seconds_per_model_median": report["seconds_per_model_median"],
                                  "failures": report["failures"]}
        result["round_trip_json"] = check("JSON (model units)", names,
                                          {n: ("json", str(links / n)) for n in names}, js,
                                          args.workers)
    result["runner"] = ("a pool of fresh Python processes (python -I, deepcad_lit never "
                        "imported), each running scripts one after another with runpy")
    if args.out:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    cwd=ROOT, capture_output=True, text=True).stdout.strip())
        record = {"name": Path(args.out).stem,
                  "command": " ".join([".venv/bin/python", "benchmarks/to_code.py",
                                       *sys.argv[1:]]),
                  "commit": commit, "working_tree_changes": dirty, **result}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
