"""Does a model's script rebuild its solid? Scripts run in fresh interpreters, measured.

A script of :mod:`deepcad_lit.cad.code` is run by a *runner*: a fresh Python process
(``python -I``: no PYTHONPATH, no user site) that never imports deepcad_lit, reads script
paths on its standard input, runs each with ``runpy`` (not as ``__main__``: nothing is
exported) in a namespace of its own and answers with the measures of its ``part``: volume,
face count, bounding box (:data:`MEASURE`, the same code measures the reference). A runner
serves many scripts one after another (a pool of them runs in parallel); a script that raises
fails alone, one that runs past ``timeout`` has its runner killed and replaced, and a
script after which ``deepcad_lit`` is in the runner's modules fails ("imported deepcad_lit":
it is not standalone) and the runner is replaced.

:func:`compare` says how two measures differ: the volume by more than ``rtol`` of the
reference's, another face count, or a bounding-box corner further than ``rtol`` times the
reference box's diagonal. No torch here.
"""

from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

#: The measures of a build123d shape ``part`` (defines ``measure(part) -> dict``); run by
#: the runners and by :func:`measure` alike, so both sides measure the same way.
MEASURE = r'''
def measure(part):
    from build123d import Compound
    box = part.bounding_box()
    shape = part if hasattr(part, "faces") else Compound(part)
    return {"volume": float(shape.volume), "faces": len(shape.faces()),
            "bbox": [[box.min.X, box.min.Y, box.min.Z], [box.max.X, box.max.Y, box.max.Z]]}
'''

_RUNNER = MEASURE + r'''
import io, json, os, runpy, sys, time, contextlib
proto = os.fdopen(os.dup(1), "w", buffering=1)     # answers; the scripts' prints go to stderr
os.dup2(2, 1)
sys.stdout = sys.stderr
for line in sys.stdin:
    path = line.rstrip("\n")
    t0 = time.perf_counter()
    try:
        ns = runpy.run_path(path, run_name="__code_check__")
        if "part" not in ns:
            raise NameError("the script defines no part")
        out = measure(ns["part"])
        if any(m == "deepcad_lit" or m.startswith("deepcad_lit.") for m in sys.modules):
            out = {"error": "imported deepcad_lit: not standalone", "restart": True}
    except BaseException as e:
        out = {"error": f"{type(e).__name__}: {e}"}
    out["seconds"] = time.perf_counter() - t0
    proto.write(json.dumps(out) + "\n")
    if out.get("restart"):
        break                                   # the next script gets a fresh runner
'''

_namespace: dict = {}


def measure(part) -> dict:
    """{volume, faces, bbox (2, 3)} of a build123d shape (:data:`MEASURE`)."""
    if "measure" not in _namespace:
        exec(MEASURE, _namespace)
    return _namespace["measure"](part)


def measure_step(path: str | os.PathLike) -> dict:
    """The measures of the solid in a STEP file."""
    from build123d import import_step
    return measure(import_step(os.fspath(path)))


def step_measures(path: str) -> tuple[str, dict]:
    """(``path``, the measures of its STEP file's solid or ``{"error": reason}``), for a pool."""
    try:
        return path, measure_step(path)
    except Exception as e:
        return path, {"error": f"STEP unreadable ({type(e).__name__}: {e})"}


def compare(ref: dict, got: dict, rtol: float = 1e-6) -> list[str]:
    """How ``got`` differs from ``ref`` (both :func:`measure`'s); [] where it does not."""
    import numpy as np

    if "error" in got:
        return [got["error"]]
    out = []
    dv = abs(got["volume"] - ref["volume"]) / max(abs(ref["volume"]), 1e-300)
    if not dv <= rtol:
        out.append(f"volume {got['volume']:.10g} against {ref['volume']:.10g} "
                   f"(relative {dv:.2e})")
    if got["faces"] != ref["faces"]:
        out.append(f"{got['faces']} faces against {ref['faces']}")
    a, b = np.asarray(ref["bbox"], np.float64), np.asarray(got["bbox"], np.float64)
    diag = float(np.linalg.norm(a[1] - a[0]))
    db = float(np.max(np.abs(a - b))) / max(diag, 1e-300)
    if not db <= rtol:
        out.append(f"bounding box off by {db:.2e} of its diagonal")
    return out


def differences(ref: dict, got: dict) -> dict:
    """The relative differences themselves (volume, box / diagonal; faces as a count)."""
    import numpy as np

    a, b = np.asarray(ref["bbox"], np.float64), np.asarray(got["bbox"], np.float64)
    diag = max(float(np.linalg.norm(a[1] - a[0])), 1e-300)
    return {"volume_rel": abs(got["volume"] - ref["volume"]) / max(abs(ref["volume"]), 1e-300),
            "faces": got["faces"] - ref["faces"],
            "bbox_rel": float(np.max(np.abs(a - b))) / diag}


# --- the runners ---------------------------------------------------------------------------

@dataclass
class _Runner:
    process: subprocess.Popen
    task: int | None = None
    since: float = 0.0


def _start(python: str) -> _Runner:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("OMP_NUM_THREADS", "1")
    proc = subprocess.Popen([python, "-I", "-c", _RUNNER], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            bufsize=1, env=env)
    return _Runner(proc)


def run_scripts(paths: Sequence[str | os.PathLike], workers: int = 2,
                timeout: float | None = 120.0, python: str | None = None,
                on_result: Callable[[int, dict], None] | None = None) -> list[dict]:
    """The measures of each script's ``part`` (or ``{"error": reason}``), each run in a
    runner (module doc), ``workers`` of them at once; ``timeout`` seconds a script (its
    first, with the runner's imports, gets twice that). In input order."""
    python = python or sys.executable
    results: list[dict | None] = [None] * len(paths)
    todo = deque(range(len(paths)))
    pool = [_start(python) for _ in range(max(1, min(workers, len(paths))))]
    fresh = {id(r): True for r in pool}
    sel = selectors.DefaultSelector()

    def done(i: int, out: dict) -> None:
        results[i] = out
        if on_result is not None:
            on_result(i, out)

    def give(r: _Runner) -> None:
        if todo:
            r.task, r.since = todo.popleft(), time.monotonic()
            r.process.stdin.write(os.fspath(paths[r.task]) + "\n")
            r.process.stdin.flush()

    def replace(r: _Runner) -> _Runner:
        sel.unregister(r.process.stdout)
        r.process.kill()
        r.process.wait()
        new = _start(python)
        fresh[id(new)] = True
        pool[pool.index(r)] = new
        sel.register(new.process.stdout, selectors.EVENT_READ, new)
        return new

    try:
        for r in pool:
            sel.register(r.process.stdout, selectors.EVENT_READ, r)
            give(r)
        while any(r.task is not None for r in pool):
            now = time.monotonic()
            limits = [r.since + (timeout * (2 if fresh[id(r)] else 1)) - now
                      for r in pool if r.task is not None and timeout]
            events = sel.select(max(0.0, min(limits)) if limits else None)
            for key, _ in events:
                r = key.data
                line = r.process.stdout.readline()
                if not line:                        # the runner died
                    code = r.process.wait()
                    done(r.task, {"error": f"runner died (exit code {code})"})
                    give(replace(r))
                    continue
                fresh[id(r)] = False
                out = json.loads(line)
                done(r.task, out)
                r.task = None
                give(replace(r) if out.pop("restart", False) else r)
            now = time.monotonic()
            for r in list(pool):
                if r.task is not None and timeout and now - r.since > timeout * (
                        2 if fresh[id(r)] else 1):
                    done(r.task, {"error": f"timeout after {timeout:g}s"})
                    give(replace(r))
    finally:
        for r in pool:
            try:
                r.process.stdin.close()
            except OSError:
                pass
            try:
                r.process.wait(5)
            except subprocess.TimeoutExpired:
                r.process.kill()
    return [r if r is not None else {"error": "not run"} for r in results]


__all__ = ["measure", "measure_step", "step_measures", "compare", "differences", "run_scripts", "MEASURE"]
