"""Throughput of the CAD pipeline: JSON -> vector -> solid -> 2000 surface points.

    .venv/bin/python benchmarks/cad_pipeline.py [--json-dir DIR] [--workers N] [--limit N]
                                                [--accuracy-models 24]

Over the files of ``cad_json/0001`` (../shared/data): JSON -> release vector (files/s, every
file, converted or not), release vector -> solid (shapes/s, the converted models) and solid ->
2000 points (shapes/s), each on one core (this process, one model after another) and on all
cores (``--workers`` processes, each timing its share of the stage; the rate is all shapes
over the span from the first start to the last end). The release's figures, for scale: 54
vector -> solid shapes/s and 112 solid -> 2000-point clouds/s on one core.

Then the accuracy of the sampler's mesh tolerance: the Chamfer distance (squared, over the
box diagonal^2) between a cloud of the default mesh and one of a much finer mesh (1/20 of the
chordal tolerance, 0.05 rad), minus the
same between two clouds of the fine mesh (the sampling noise): what the tolerances add.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

from deepcad_lit.cad import CADFormatError, InvalidSolidError, load_json
from deepcad_lit.cad.points import (ANGULAR_TOLERANCE, REL_MESH_TOLERANCE, mesh_tolerance,
                                    sample_points)
from deepcad_lit.cad.solid import build_solid

print = functools.partial(print, flush=True)  # noqa: A001  (progress shows as it comes)
ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))
N_POINTS = 2000


def to_vectors(paths):
    out = []
    for p in paths:
        try:
            out.append(load_json(p).to_vector("release"))
        except CADFormatError:
            out.append(None)
    return out


def to_solids(vecs):
    out = []
    for v in vecs:
        try:
            out.append(build_solid(v))
        except (InvalidSolidError, CADFormatError):
            out.append(None)
    return out


def to_points(solids):
    out = []
    for s in solids:
        try:
            out.append(sample_points(s, N_POINTS, seed=0))
        except InvalidSolidError:
            out.append(None)
    return out


def timed(stage, items):
    t0 = time.perf_counter()
    out = stage(items)
    return out, t0, time.perf_counter()


_BARRIER = None


def _init(barrier) -> None:
    global _BARRIER
    _BARRIER = barrier


def _worker(task):
    """One worker's share: prepare its inputs untimed, wait for the others, time the stage."""
    stage, paths = task
    if stage == "json":
        items, run = paths, to_vectors
    else:
        items = [v for v in to_vectors(paths) if v is not None]
        run = to_solids
        if stage == "points":
            items = [s for s in to_solids(items) if s is not None]
            run = to_points
    _BARRIER.wait()
    _, t0, t1 = timed(run, items)
    return len(items), t0, t1


def all_cores(stage, paths, workers) -> float:
    shares = [(stage, paths[k::workers]) for k in range(workers)]
    # Not "fork": this process has run the kernel, whose thread pools a fork would copy.
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["deepcad_lit.cad.solid", "deepcad_lit.cad.points"])
    with ctx.Pool(workers, initializer=_init, initargs=(ctx.Barrier(workers),)) as pool:
        parts = pool.map(_worker, shares)
    n = sum(p[0] for p in parts)
    return n / (max(p[2] for p in parts) - min(p[1] for p in parts))


def chamfer(a, b) -> float:
    from scipy.spatial import cKDTree
    return float((cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean())


def accuracy(solids, n_models: int) -> tuple[float, float, float]:
    """(mean excess, max excess, mean noise) of CD / diagonal^2 over ``n_models`` solids; the
    fine mesh: 1/20 of the chordal tolerance and 0.05 rad."""
    step = max(1, len(solids) // max(n_models, 1))
    excess, noise = [], []
    for s in solids[::step][:n_models]:
        diag2 = float(s.bounding_box(optimal=False).diagonal) ** 2
        fine_tol = mesh_tolerance(s) / 20
        fine = [sample_points(s, N_POINTS, seed=k, tolerance=fine_tol, angular_tolerance=0.05)
                for k in (10, 11, 12)]
        ours = [sample_points(s, N_POINTS, seed=k) for k in (20, 21)]
        base = np.mean([chamfer(fine[0], fine[1]), chamfer(fine[0], fine[2])]) / diag2
        test = np.mean([chamfer(fine[0], ours[0]), chamfer(fine[0], ours[1])]) / diag2
        excess.append(test - base)
        noise.append(base)
    return float(np.mean(excess)), float(np.max(excess)), float(np.mean(noise))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json-dir", type=Path, default=SHARED / "deepcad" / "cad_json" / "0001")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--limit", type=int, default=None, help="first N files only")
    ap.add_argument("--accuracy-models", type=int, default=24)
    args = ap.parse_args()
    if not args.json_dir.is_dir():
        sys.exit(f"no data at {args.json_dir}")
    paths = sorted(args.json_dir.glob("*.json"))[: args.limit]
    print(f"{len(paths)} files of {args.json_dir}; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores (rates are rough while the machine is shared)")

    vecs, t0, t1 = timed(to_vectors, paths)
    converted = [v for v in vecs if v is not None]
    print(f"JSON -> vector : one core {len(paths) / (t1 - t0):7.1f} files/s   "
          f"all {args.workers} cores {all_cores('json', paths, args.workers):7.1f} files/s   "
          f"({len(converted)} converted)")
    solids, t0, t1 = timed(to_solids, converted)
    valid = [s for s in solids if s is not None]
    print(f"vector -> solid: one core {len(converted) / (t1 - t0):7.1f} shapes/s  "
          f"all {args.workers} cores {all_cores('solid', paths, args.workers):7.1f} shapes/s  "
          f"({len(valid)} valid)   [release: 54 shapes/s on one core]")
    _, t0, t1 = timed(to_points, valid)
    print(f"solid -> {N_POINTS} pts: one core {len(valid) / (t1 - t0):7.1f} shapes/s  "
          f"all {args.workers} cores {all_cores('points', paths, args.workers):7.1f} shapes/s  "
          f"[release: 112 shapes/s on one core]")
    if args.accuracy_models:
        mean_x, max_x, noise = accuracy(valid, args.accuracy_models)
        print(f"mesh tolerance {REL_MESH_TOLERANCE:g} x diagonal, {ANGULAR_TOLERANCE} rad: "
              f"CD excess over a much finer mesh (1/20 chordal, 0.05 rad) {mean_x:.1e} mean, "
              f"{max_x:.1e} max "
              f"(x diagonal^2; sampling noise {noise:.1e}; the reported scale 1e-3)")


if __name__ == "__main__":
    main()
