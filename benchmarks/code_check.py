"""Do the scripts beside a folder's STEP files rebuild them? Every ``NAME.py`` run afresh.

    .venv/bin/python benchmarks/code_check.py DIR [DIR ...] [--workers 2] [--out RESULT.json]

For every ``NAME.step`` under each ``DIR`` (any depth: a main job's run folder, with its
``reconstructions/`` and ``generated/models/``; ``task=pc2cad``'s ``out``; ``task=generate``'s):
the script ``NAME.py`` beside it is run in a runner -- a pool of ``--workers`` fresh Python
processes (``python -I``; deepcad_lit is never imported there, a script that imports it fails)
running scripts one after another with ``runpy`` (:func:`deepcad_lit.cad.code_check.
run_scripts`) -- and the solid it makes is measured against the STEP file's, read back with
build123d: the volume within 1e-6 (relative), the same face count, the bounding box within 1e-6
of its diagonal (a STEP file keeps coordinates to about 1e-7 of the volume). A STEP file with
no script beside it is counted and named; a script with no STEP beside it is run (it must
make a part) but has nothing to be compared with.

Prints a line per folder and every exception with its reason; ends with one JSON line (also
``--out``, with the command, commit and CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def check_folder(folder: Path, workers: int) -> dict:
    from deepcad_lit.cad.code_check import compare, differences, run_scripts, step_measures

    def visible(p: Path) -> bool:
        return not any(part.startswith(".") for part in p.relative_to(folder).parts)

    steps = sorted(p for p in folder.rglob("*.step") if visible(p))
    # the models' scripts: those beside a STEP file or a vector file of the same name
    scripts = sorted(p for p in folder.rglob("*.py") if visible(p) and any(
        p.with_suffix(s).is_file() for s in (".step", ".h5")))
    no_script = [str(p.relative_to(folder)) for p in steps if not p.with_suffix(".py").is_file()]
    with ProcessPoolExecutor(workers) as pool:
        refs = dict(pool.map(step_measures, [str(p.with_suffix(".step")) for p in scripts
                                             if p.with_suffix(".step").is_file()]))
    got = run_scripts(scripts, workers=workers)
    out = {"folder": str(folder), "step_files": len(steps), "scripts": len(scripts),
           "step_without_script": no_script, "equal": 0, "different": {}, "failed": {},
           "without_step": 0, "worst_equal": {"volume_rel": 0.0, "bbox_rel": 0.0}}
    for p, g in zip(scripts, got):
        name = str(p.relative_to(folder))
        if "error" in g:
            out["failed"][name] = g["error"]
            continue
        step = str(p.with_suffix(".step"))
        if step not in refs:
            out["without_step"] += 1
            continue
        if "error" in refs[step]:
            out["failed"][name] = refs[step]["error"]
            continue
        bad = compare(refs[step], g)
        if bad:
            out["different"][name] = "; ".join(bad)
        else:
            out["equal"] += 1
            d = differences(refs[step], g)
            out["worst_equal"] = {k: max(out["worst_equal"][k], d[k])
                                  for k in out["worst_equal"]}
    w = out["worst_equal"]
    print(f"{folder}: {len(steps)} STEP files, {len(scripts)} scripts: {out['equal']} rebuild "
          f"their STEP file's solid, {len(out['different'])} differ, {len(out['failed'])} "
          f"fail, {len(no_script)} STEP files without a script, {out['without_step']} scripts "
          f"without a STEP file; largest difference of the equal ones: volume "
          f"{w['volume_rel']:.1e}, box {w['bbox_rel']:.1e}")
    for name, reason in sorted(out["different"].items()):
        print(f"  differs: {name}: {reason}")
    for name, reason in sorted(out["failed"].items()):
        print(f"  fails: {name}: {reason}")
    for name in no_script:
        print(f"  no script: {name}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from deepcad_lit.machine import cpu_name

    folders = [check_folder(Path(f), args.workers) for f in args.folders]
    result = {"folders": folders, "cpu": cpu_name(), "workers": args.workers,
              "all_equal": all(not f["different"] and not f["failed"]
                               and not f["step_without_script"] for f in folders)}
    if args.out:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True).stdout.strip()
        record = {"name": Path(args.out).stem,
                  "command": " ".join([".venv/bin/python", "benchmarks/code_check.py",
                                       *sys.argv[1:]]), "commit": commit, **result}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
