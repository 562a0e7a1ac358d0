"""A procedural dataset on disk in the release's layout: parallel, atomic, resumable, the same
files for a seed whatever the number of workers."""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.atomic import write_text
from deepcad_lit.cad.errors import CADError, CADFormatError
from deepcad_lit.cad.h5io import read_vec, write_vec
from deepcad_lit.cad.json_io import parse_json
from deepcad_lit.machine import unpin, usable_cores

from .distributions import GENERATOR_VERSION
from .model import draw_model, model_id, model_rng
from .part import extent_semantics


@dataclass
class ModelResult:
    """One model of a dataset run: its id, its vector's length and extrusions, the draws it took
    (None: found on disk from an earlier run), the reasons of rejected draws, or its error."""

    index: int
    id: str
    n_rows: int = 0
    n_ext: int = 0
    tries: int | None = None
    rejected: list[str] = field(default_factory=list)
    seconds: float = 0.0
    error: str | None = None


def _paths(out: Path, index: int) -> tuple[str, Path, Path]:
    mid = model_id(index)
    return mid, out / "cad_json" / f"{mid}.json", out / "cad_vec" / f"{mid}.h5"


def _vec_result(index: int, mid: str, vec: np.ndarray, **kw) -> ModelResult:
    return ModelResult(index, mid, int(len(vec)), int(np.count_nonzero(vec[:, 0] == M.EXT_IDX)), **kw)


def generate_one(out: str | os.PathLike, seed: int, index: int) -> ModelResult:
    """Model ``index`` of the dataset of ``seed`` into ``out`` (skipped if both files exist)."""
    out = Path(out)
    mid, json_path, vec_path = _paths(out, index)
    if json_path.exists() and vec_path.exists():
        try:
            return _vec_result(index, mid, read_vec(vec_path))
        except CADFormatError:
            pass                      # unreadable: make it again
    t0 = time.perf_counter()
    try:
        draw = draw_model(model_rng(seed, index), name=mid)
        seq = parse_json(draw.doc, mid)
        vec = seq.to_vector("release")
        write_text(json_path, json.dumps(draw.doc, separators=(",", ":")))
        write_vec(vec_path, vec)
    except CADError as e:
        return ModelResult(index, mid, error=str(e), seconds=time.perf_counter() - t0)
    except Exception as e:          # a bug drawing one model fails that model, not the batch
        return ModelResult(index, mid, error=f"{mid}: {type(e).__name__}: {e}",
                           seconds=time.perf_counter() - t0)
    return _vec_result(index, mid, vec, tries=draw.tries, rejected=draw.rejected,
                       seconds=time.perf_counter() - t0)


def _generate_chunk(out: str, seed: int, indices: Sequence[int]) -> list[ModelResult]:
    return [generate_one(out, seed, i) for i in indices]


def _default_workers() -> int:
    return usable_cores()         # the cores before a training pinned its torch threads


def _pool(workers: int) -> ProcessPoolExecutor:
    # forkserver: workers fork from a clean process that imported the kernel once (forking a
    # caller that holds threads, e.g. torch's, can copy held locks; spawn re-imports per worker)
    import multiprocessing as mp
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["deepcad_lit.data.procedural"])
    # unpin: every core, where the caller's torch threads avoid a busy one (machine.py)
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=unpin)


def split_ids(ids: Sequence[str], seed: int) -> dict[str, list[str]]:
    """90/5/5 train/validation/test, shuffled by ``seed``; each list sorted."""
    ids = sorted(ids)
    order = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED])).permutation(len(ids))
    n_val = int(round(0.05 * len(ids)))
    n_test = int(round(0.05 * len(ids)))
    val = sorted(ids[i] for i in order[:n_val])
    test = sorted(ids[i] for i in order[n_val:n_val + n_test])
    train = sorted(ids[i] for i in order[n_val + n_test:])
    return {"train": train, "validation": val, "test": test}


def generate_dataset(out: str | os.PathLike, n: int, seed: int = 0, workers: int | None = None,
                     chunk: int = 8, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Write ``n`` procedural models into ``out`` in the release's layout.

    ``out/cad_json/XXXX/ID.json`` (DeepCAD JSON), ``out/cad_vec/XXXX/ID.h5`` (release
    encoding), ``out/train_val_test_split.json`` (90/5/5, keys train/validation/test, ids
    "XXXX/ID") and ``out/generate_report.json``. Model ``i`` comes from the seed
    (``seed``, ``i``) alone, so the files do not depend on ``workers`` (None: all cores; 0 or
    1: in this process). Every file is written atomically; models already on disk are kept
    (resume); a folder made with another seed or generator version is refused (ValueError).
    ``progress(done, total)`` is called as models finish. Returns the report: counts, speed,
    the share of first draws that were valid, rejection reasons, failures.
    """
    out = Path(out)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "procedural.json"
    # the builder's reading of extents decides what the JSON means: a folder made under
    # another reading is not resumed
    meta = {"generator_version": GENERATOR_VERSION, "seed": int(seed), "extents": extent_semantics()}
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old != meta:
            raise ValueError(f"{out} holds a procedural dataset of {old}, not {meta}: "
                             "choose another folder, or the same seed and generator")
    else:
        write_text(meta_path, json.dumps(meta))
    workers = _default_workers() if workers is None else int(workers)
    t0 = time.perf_counter()
    results: dict[int, ModelResult] = {}

    def done(rs: Iterable[ModelResult]) -> None:
        for r in rs:
            results[r.index] = r
        if progress is not None:
            progress(len(results), n)

    if progress is not None:
        progress(0, n)
    todo = list(range(n))
    if workers <= 1 or n <= chunk:
        for i in todo:
            done([generate_one(out, seed, i)])
    else:
        # A worker killed by the kernel breaks the pool: start a new one for what is left
        # (the files written so far stay), at most three times.
        for _ in range(3):
            todo = [i for i in range(n) if i not in results]
            if not todo:
                break
            try:
                with _pool(workers) as pool:
                    futures = [pool.submit(_generate_chunk, str(out), seed, todo[k:k + chunk])
                               for k in range(0, len(todo), chunk)]
                    for fut in futures:
                        done(fut.result())
            except BrokenProcessPool:
                continue
        for i in range(n):
            if i not in results:
                results[i] = ModelResult(i, model_id(i), error="worker crashed")
    seconds = time.perf_counter() - t0
    ordered = [results[i] for i in range(n)]
    ok = [r for r in ordered if r.error is None]
    split = split_ids([r.id for r in ok], seed)
    write_text(out / "train_val_test_split.json", json.dumps(split, indent=1))
    made = [r for r in ok if r.tries is not None]
    reasons = Counter(_reason_class(x) for r in made for x in r.rejected)
    report = {
        "n": n, "seed": int(seed), "generator_version": GENERATOR_VERSION, "workers": workers,
        "written": len(made), "resumed": len(ok) - len(made), "failed": len(ordered) - len(ok),
        "seconds": seconds, "models_per_s": (len(made) / seconds) if seconds > 0 and made else None,
        "first_draw_valid": (sum(r.tries == 1 for r in made) / len(made)) if made else None,
        "draws": sum(r.tries for r in made),
        "rejections": dict(reasons.most_common()),
        "failures": {r.id: r.error for r in ordered if r.error is not None},
        "split": {k: len(v) for k, v in split.items()},
    }
    write_text(out / "generate_report.json", json.dumps(report, indent=1))
    report["results"] = ordered
    return report


def _reason_class(reason: str) -> str:
    return reason.split(":", 1)[0].split(" (", 1)[0].strip()
