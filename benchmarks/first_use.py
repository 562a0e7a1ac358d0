"""The main job's first use: what ``python -m deepcad_lit`` makes on a fresh clone before its
budget's clock starts, each piece timed, for this tree's code and another commit's side by side.

    .venv/bin/python benchmarks/first_use.py [--n 2000] [--pool 65536] [--workers N]
                                             [--old REV] [--out JSON]

The pieces, as ``CADDataModule.prepare_data`` and ``setup`` make them for ``data=procedural``
(``conf/data/procedural.yaml``: 2,000 models, a pool of 65,536) into an empty data root:

1. ``dataset``: the procedural data set, ``--n`` models drawn, each solid built and checked,
   JSON and vector written (``generate_dataset``, worker processes), then packed into
   ``vectors.h5`` (``pack_tree``);
2. ``pool``: the stream's pool, ``--pool`` models, vectors only (``ensure_pool``: shards made
   by worker processes, then packed into one file);
3. ``open``: the stream opened as the training reads it: the split's vectors read and the
   pool's vectors equal to a validation or test vector left out (``setup`` and
   ``setup_stream``).

Each code runs in a child process of its own (a fresh interpreter, as a first run is) on an
empty root: this tree's ``src/``, and with ``--old REV`` the ``src/`` of commit REV unpacked by
``git archive`` into a temporary folder. The two roots are then compared: the ids and vectors
of the packed data set and of the pool, and the data set's JSON files (sha256 of each whole).
Prints each piece's seconds and ends in one JSON line: the CPU, the seconds of each piece for
each code, the speed-ups, and whether the two made the same models.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PIECES = ("dataset", "pool", "open")


def first_use(root: Path, n: int, pool: int, workers: int | None) -> dict:
    """The pieces into the empty ``root`` with the ``deepcad_lit`` this process imports: their
    seconds and the reports the makers wrote."""
    t0 = time.perf_counter()
    from deepcad_lit.data.convert import pack_tree
    from deepcad_lit.data.datamodule import CADDataModule
    from deepcad_lit.data.procedural import generate_dataset
    from deepcad_lit.data.stream import ensure_pool, pool_folder
    out: dict = {"imports": time.perf_counter() - t0}
    t0 = time.perf_counter()
    generate_dataset(root, n, seed=0, workers=workers)
    pack_tree(root)
    out["dataset"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    path = ensure_pool(pool_folder(root, 0, False), pool, seed=0, checked=False, workers=workers)
    out["pool"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    dm = CADDataModule(root=str(root), generate={"n": n, "seed": 0, "workers": workers},
                       stream={"enabled": True, "pool": pool, "workers": workers})
    dm.prepare_data()                                   # finds everything made: reads only
    dm.setup("fit")
    dm.setup_stream()
    out["open"] = time.perf_counter() - t0
    out["excluded"] = int(dm.stream_excluded)
    out["pool_path"] = str(path)
    for name, report in (("dataset_report", root / "generate_report.json"),
                         ("pool_report", path.parent / "stream_report.json")):
        r = json.loads(report.read_text())
        out[name] = {k: r.get(k) for k in ("workers", "seconds", "models_per_s", "written",
                                           "made", "draws", "failed")}
    return out


def _child(src: Path, root: Path, args) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, __file__, "--child", str(root), "--n", str(args.n),
           "--pool", str(args.pool)] + (["--workers", str(args.workers)] if args.workers else [])
    run = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if run.returncode != 0:
        sys.exit(f"first use with {src} failed:\n{run.stderr[-4000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _digest_store(path: Path) -> str:
    import numpy as np

    from deepcad_lit.data.store import PackedStore
    store = PackedStore(path)
    h = hashlib.sha256()
    for mid in store.ids:
        h.update(mid.encode())
        h.update(np.ascontiguousarray(store.get(mid), dtype=np.int64).tobytes())
    return h.hexdigest()


def _digest_json(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted((root / "cad_json").rglob("*.json")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def made(root: Path, pool_path: str) -> dict:
    """sha256 of what a first use made in ``root``: the packed data set, the data set's JSON
    files, the pool."""
    return {"dataset_vectors": _digest_store(root / "vectors.h5"),
            "dataset_json": _digest_json(root), "pool_vectors": _digest_store(Path(pool_path))}


def _commit(rev: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], capture_output=True,
                          text=True, check=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000, help="models of the data set")
    ap.add_argument("--pool", type=int, default=65536, help="models of the stream's pool")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--old", default=None, help="also the code of this commit, and compare")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON line here")
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(first_use(args.child, args.n, args.pool, args.workers)))
        return

    sys.path.insert(0, str(ROOT / "src"))
    from deepcad_lit.machine import cpu_name
    cpu = cpu_name()
    print(f"CPU: {cpu}, {os.cpu_count()} cores; {args.n} models, a pool of {args.pool}")
    codes = {"new": (ROOT / "src", _commit("HEAD"))}
    figures: dict = {"cpu": cpu, "cores": os.cpu_count(), "n": args.n, "pool": args.pool,
                     "workers": args.workers}
    with tempfile.TemporaryDirectory(prefix="first-use-") as tmp:
        tmp = Path(tmp)
        if args.old:
            old_src = tmp / "old"
            old_src.mkdir()
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.old, "src"],
                                     capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", str(old_src)], input=archive, check=True)
            codes = {"old": (old_src / "src", _commit(args.old)), **codes}
        runs, digests = {}, {}
        for name, (src, commit) in codes.items():
            root = tmp / f"data_{name}"
            runs[name] = {"commit": commit, **_child(src, root, args)}
            runs[name]["total"] = sum(runs[name][p] for p in PIECES)
            digests[name] = made(root, runs[name].pop("pool_path"))
            print(f"{name} ({commit[:10]}): " + ", ".join(
                f"{p} {runs[name][p]:.1f} s" for p in PIECES)
                  + f"; first use {runs[name]['total']:.1f} s, {runs[name]['excluded']} pool "
                  f"models left out")
    figures["runs"] = runs
    figures["made"] = digests
    if "old" in runs:
        figures["speedup"] = {p: runs["old"][p] / runs["new"][p] for p in PIECES + ("total",)}
        figures["saved_s"] = runs["old"]["total"] - runs["new"]["total"]
        figures["same_models"] = {k: digests["old"][k] == digests["new"][k]
                                  for k in digests["new"]}
        print("speed-up: " + ", ".join(f"{p} x{v:.2f}" for p, v in figures["speedup"].items())
              + f"; {figures['saved_s']:.1f} s saved")
        print("the same models: " + ", ".join(f"{k} {v}" for k, v in
                                              figures["same_models"].items()))
    line = json.dumps(figures)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(line + "\n")
    print(line)


if __name__ == "__main__":
    main()
