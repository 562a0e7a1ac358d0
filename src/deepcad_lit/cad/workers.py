"""Solids and point clouds of many models at once, in worker processes that may die.

The kernel can hang on a model or crash its process (a segfault in OpenCascade). A plain
``multiprocessing.Pool`` loses its bookkeeping when a worker dies, so this module keeps its own
small pool: each worker is a ``multiprocessing.Process`` with a pipe, does one task at a time,
and the parent watches every task's clock and every worker's sentinel. A task that runs past
its time limit has its worker killed; a worker that dies takes only its current task with it.
Either way that one model is marked invalid with a reason and a fresh worker takes its place::

    "timeout after 30s"               the time limit ran out
    "worker crashed (signal 11)"      the worker died by a signal (11: segfault)
    "worker crashed (exit code 3)"    the worker exited on its own
    the CADError's reason             InvalidSolidError / CADFormatError from the job
    "TypeName: message"               any other exception from the job

Workers come from the "forkserver" context with the kernel modules preloaded: each worker is a
fork of a clean, single-threaded server that imported build123d once (forking the caller could
copy held locks of its threads, e.g. torch's; "spawn" would import build123d, ~4 s, per worker
and per restart).

Clouds are cached on disk (:class:`CloudCache`): one h5 file per (input bytes, n points, seed,
code version), so a rerun samples nothing it sampled before; kernel failures are cached too,
timeouts and crashes are not (they depend on the machine's load). No torch here.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import re
import signal
import time
import warnings
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any, Union

import h5py
import numpy as np

from deepcad_lit.machine import unpin, usable_cores
from deepcad_lit.progress import progress_bar

from . import macro as M
from .atomic import atomic_path
from .errors import CADError, CADFormatError

# An item: an (N, 17) int vector (padding allowed), or the path of a DeepCAD JSON file
# (built in normalised units) or of a release vector file (.h5, dataset ``vec``).
CloudItem = Union[np.ndarray, str, os.PathLike]
# A job: (payload, n_points, seed) -> (n_points, 3) points. Must be picklable (top level).
CloudJob = Callable[[Any, int, int], np.ndarray]

# The kernel modules each worker should find already imported (see the module docstring).
PRELOAD = ("deepcad_lit.cad.solid", "deepcad_lit.cad.points", "deepcad_lit.cad.json_io")
# Bump when the meaning of a cached cloud changes in a way the hashed sources don't show.
CACHE_FORMAT = 1
# A worker that has not said it is ready after this long is a broken start, not a bad model.
STARTUP_TIMEOUT_S = 300.0
# The reason of a task that a run's time limit ended before it was done (run_jobs).
TIME_LIMIT_REASON = "not built: the time limit ran out"


@dataclass(frozen=True)
class CloudResult:
    """One model's outcome: ``points`` (n, 3) float32 in normalised units, or ``reason``."""

    points: np.ndarray | None
    reason: str | None = None
    seconds: float = 0.0          # worker time (build + sample); 0 for a cache hit
    cached: bool = False

    @property
    def valid(self) -> bool:
        return self.points is not None


def failure_class(reason: str) -> str:
    """The class of a failure ``reason`` for tallies: its text before the first ':' or '('.

    >>> failure_class("boolean failed: StdFail_NotDone")
    'boolean failed'
    >>> failure_class("worker crashed (signal 11)")
    'worker crashed'
    >>> failure_class("row 7: curve before any SOL")
    'curve before any SOL'
    """
    reason = re.sub(r"^row \d+: ", "", reason)       # a decoder error names its row
    for sep in (":", " ("):
        reason = reason.split(sep, 1)[0]
    if reason.startswith("timeout after"):
        return "timeout"
    return reason.strip()


# --- the default job ---------------------------------------------------------------------

def build_and_sample(item: CloudItem, n_points: int = 2000, seed: int = 0) -> np.ndarray:
    """(n_points, 3) float32 points on the solid of one item, in normalised units.

    A vector is built as it is (it is normalised by construction); a DeepCAD JSON file is
    normalised first (scaled by ``seq.normalization_scale()``, no centring), the release's way
    of making ground-truth clouds; a ``.h5`` path is read as a release vector file. Raises
    CADFormatError / InvalidSolidError naming the item.
    """
    from .points import sample_points
    from .solid import build_solid

    if isinstance(item, (str, os.PathLike)):
        path = os.fspath(item)
        if path.endswith(".json"):
            from .json_io import load_json
            model: Any = load_json(path).normalize()
        elif path.endswith(".h5"):
            from .h5io import read_vec
            model = read_vec(path)
        else:
            raise CADFormatError("not a .json or .h5 file", path)
        name = path
    else:
        model, name = np.asarray(item), None
    solid = build_solid(model, name)
    return np.asarray(sample_points(solid, n_points, seed), dtype=np.float32)


# --- the cache -----------------------------------------------------------------------------

_CODE_VERSION: str | None = None


# The modules of cad/ whose code decides a cloud (their sources are hashed into every key).
CLOUD_MODULES = ("macro", "errors", "curves", "plane", "sequence", "json_io", "h5io", "solid",
                 "mesh", "points")


def code_version() -> str:
    """A hash of everything a cloud depends on besides its input: the sources of
    :data:`CLOUD_MODULES`, the kernel and sampler versions, :data:`CACHE_FORMAT`."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        from importlib.metadata import PackageNotFoundError, version
        h = hashlib.sha256(f"format {CACHE_FORMAT}\n".encode())
        for dist in ("build123d", "cadquery-ocp-novtk", "cadquery-ocp", "trimesh", "numpy"):
            try:
                h.update(f"{dist} {version(dist)}\n".encode())
            except PackageNotFoundError:
                pass
        folder = Path(__file__).resolve().parent
        for name in CLOUD_MODULES:
            src = folder / f"{name}.py"
            h.update(name.encode() + b"\0" + (src.read_bytes() if src.exists() else b""))
        _CODE_VERSION = h.hexdigest()[:16]
    return _CODE_VERSION


def canonical_vector(vec: np.ndarray) -> np.ndarray:
    """``vec`` as int64 cut after its first EOS row: padded and unpadded give the same bytes."""
    vec = np.ascontiguousarray(np.asarray(vec), dtype=np.int64)
    if vec.ndim == 2 and vec.shape[0]:
        eos = np.flatnonzero(vec[:, 0] == M.EOS_IDX)
        if eos.size:
            vec = vec[: eos[0] + 1]
    return np.ascontiguousarray(vec)


def cloud_key(item: CloudItem, n_points: int, seed: int, job: CloudJob | None = None) -> str:
    """The content key of an item's cloud: sha256 of its bytes + n_points + seed + code."""
    h = hashlib.sha256()
    h.update(f"{code_version()} n={int(n_points)} seed={int(seed)}\n".encode())
    if job is not None and job is not build_and_sample:
        h.update(f"job {job.__module__}.{getattr(job, '__qualname__', repr(job))}\n".encode())
    if isinstance(item, (str, os.PathLike)):
        path = Path(item)
        h.update(f"file {path.suffix}\n".encode())
        h.update(path.read_bytes())
    else:
        vec = canonical_vector(item)
        h.update(f"vec {vec.shape}\n".encode())
        h.update(vec.tobytes())
    return h.hexdigest()


class CloudCache:
    """Sampled clouds on disk: ``root/KE/KEY.h5`` with dataset ``points`` (n, 3) float32, or
    no dataset and attribute ``reason`` for a model the kernel rejects.

    Writes are atomic (temp file + ``os.replace``); an entry that cannot be read is deleted
    and reported as a miss, so it is rebuilt.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.h5"

    def get(self, key: str, n_points: int | None = None) -> CloudResult | None:
        path = self.path(key)
        if not path.exists():
            return None
        try:
            with h5py.File(path, "r") as f:
                if "points" in f:
                    pts = np.asarray(f["points"][()], dtype=np.float32)
                    if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all() or (
                            n_points is not None and pts.shape[0] != n_points):
                        raise ValueError(f"bad points of shape {pts.shape}")
                    return CloudResult(pts, None, 0.0, True)
                reason = f.attrs["reason"]
                return CloudResult(None, str(reason), 0.0, True)
        except Exception as e:             # corrupt or foreign: rebuild it
            warnings.warn(f"cloud cache entry {path} unreadable ({type(e).__name__}: {e}); "
                          "rebuilding it", RuntimeWarning, stacklevel=2)
            path.unlink(missing_ok=True)
            return None

    def put(self, key: str, result: CloudResult) -> None:
        with atomic_path(self.path(key)) as tmp, h5py.File(tmp, "w") as f:
            if result.points is not None:
                f.create_dataset("points", data=np.asarray(result.points, np.float32))
            else:
                f.attrs["reason"] = result.reason or ""
            f.attrs["seconds"] = result.seconds


def _cacheable(result: CloudResult) -> bool:
    """Points, and the kernel's own verdicts; not timeouts, crashes or a run's time limit (the
    machine's doing)."""
    return result.valid or (result.reason != TIME_LIMIT_REASON and failure_class(
        result.reason or "") not in ("timeout", "worker crashed"))


# --- the pool ------------------------------------------------------------------------------

_READY = "ready"


def _die_with_parent() -> None:
    """Linux: have the kernel kill this worker when its parent dies (a worker stuck in the
    kernel's C code would otherwise outlive a killed run)."""
    try:
        import ctypes
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def _worker_main(conn, job: CloudJob, n_points: int, seed: int) -> None:
    """A worker's loop: receive (index, payload), send (index, points, reason, seconds)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C is the parent's to handle
    _die_with_parent()
    unpin()               # every core, where the parent's torch threads avoid a busy one
    conn.send(_READY)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return                                    # the parent is gone
        if msg is None:
            return
        index, payload = msg
        t0 = time.perf_counter()
        try:
            pts = np.asarray(job(payload, n_points, seed), dtype=np.float32)
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise ValueError(f"job returned points of shape {pts.shape}")
            out = (index, pts, None)
        except CADError as e:
            out = (index, None, e.reason)
        except Exception as e:
            out = (index, None, f"{type(e).__name__}: {e}")
        conn.send(out + (time.perf_counter() - t0,))


def default_workers() -> int:
    """All the cores this process may use (those it had before a training pinned its torch
    threads to the free ones: :func:`deepcad_lit.machine.usable_cores`)."""
    return usable_cores()


def pool_context(method: str = "forkserver"):
    """The multiprocessing context of the pool; forkserver preloads :data:`PRELOAD`."""
    ctx = mp.get_context(method)
    if method == "forkserver":
        # Only takes effect if this process has not started its fork server yet.
        ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def warm_up(context: str = "forkserver") -> None:
    """Start the fork server now (it imports the kernel, ~4 s, while the caller goes on with
    its own imports); the first pool then starts at once. No-op for other contexts."""
    if context == "forkserver":
        pool_context(context)
        from multiprocessing import forkserver
        forkserver.ensure_running()


class _Worker:
    def __init__(self, ctx, job: CloudJob, n_points: int, seed: int):
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_worker_main, args=(child, job, n_points, seed),
                                   daemon=True, name="deepcad-cloud-worker")
        self.process.start()
        child.close()
        self.ready = False
        self.index: int | None = None      # the task it is working on
        self.since = time.monotonic()      # when it started, or got its task

    def give(self, index: int, payload: Any) -> None:
        self.index, self.since = index, time.monotonic()
        self.conn.send((index, payload))

    def death_reason(self) -> str:
        self.process.join(5)
        code = self.process.exitcode
        if code is None:
            return "worker crashed (unknown cause)"
        if code < 0:
            return f"worker crashed (signal {-code})"
        return f"worker crashed (exit code {code})"

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(2)
        self.kill()


def run_jobs(payloads: Sequence[Any], job: CloudJob, n_points: int, seed: int,
             workers: int, timeout: float | None,
             on_result: Callable[[int, CloudResult], None], context: str = "forkserver",
             time_limit: float | None = None) -> None:
    """Run ``job(payload, n_points, seed)`` on every payload in ``workers`` processes.

    ``on_result(index, result)`` is called in this process as each task finishes (in finishing
    order). A task past ``timeout`` seconds (None: no limit) has its worker killed; a dead worker
    fails its task; either way a new worker replaces it and the run goes on.
    ``time_limit``: seconds for the whole run from the moment its first worker is ready (the
    pool's start-up is not counted; None: no limit); when they are up, the tasks not started
    yet and those still running fail with :data:`TIME_LIMIT_REASON` (the tasks are given out
    in order, so the first ones are the ones done).
    ``workers=0`` runs the jobs here, one after another, with no isolation and no time limit
    per task (for debugging); ``time_limit`` still ends the run between two tasks.
    """
    if workers == 0:
        end = None if time_limit is None else time.monotonic() + float(time_limit)
        for index, payload in enumerate(payloads):
            if end is not None and time.monotonic() > end:
                on_result(index, CloudResult(None, TIME_LIMIT_REASON))
                continue
            t0 = time.perf_counter()
            try:
                pts, reason = np.asarray(job(payload, n_points, seed), dtype=np.float32), None
            except CADError as e:
                pts, reason = None, e.reason
            except Exception as e:
                pts, reason = None, f"{type(e).__name__}: {e}"
            on_result(index, CloudResult(pts, reason, time.perf_counter() - t0))
        return
    todo = deque(enumerate(payloads))
    if not todo:
        return
    ctx = pool_context(context)
    pool = [_Worker(ctx, job, n_points, seed) for _ in range(min(workers, len(todo)))]
    failed_starts = 0
    end = None                          # the time limit's end, once a worker is ready

    def retire(w: _Worker) -> None:
        """Kill ``w``; a fresh worker takes its place while there is work left."""
        w.kill()
        if todo:
            pool[pool.index(w)] = _Worker(ctx, job, n_points, seed)
        else:
            pool.remove(w)

    try:
        while todo or any(w.index is not None for w in pool):
            if end is not None and time.monotonic() > end:
                for w in pool:                      # the run's time is up
                    if w.index is not None:
                        on_result(w.index, CloudResult(None, TIME_LIMIT_REASON))
                        w.index = None
                while todo:
                    on_result(todo.popleft()[0], CloudResult(None, TIME_LIMIT_REASON))
                break
            for w in pool:
                if w.ready and w.index is None and todo:
                    task = todo.popleft()
                    try:
                        w.give(*task)
                    except OSError:                 # it died since: its sentinel will say so
                        w.index = None
                        todo.appendleft(task)
            now = time.monotonic()
            deadlines = [w.since + (timeout if w.ready else STARTUP_TIMEOUT_S)
                         for w in pool if (w.index is not None and timeout) or not w.ready]
            if end is not None:
                deadlines.append(end)
            wait_s = max(0.0, min(deadlines) - now) if deadlines else None
            wait([w.conn for w in pool] + [w.process.sentinel for w in pool], wait_s)
            now = time.monotonic()
            for w in list(pool):
                msg = None
                try:
                    if w.conn.poll():
                        msg = w.conn.recv()
                except (EOFError, OSError):
                    msg = None                      # died mid-message: handled as a death
                if msg == _READY:
                    w.ready, w.since, failed_starts = True, now, 0
                    if end is None and time_limit is not None:
                        end = now + float(time_limit)
                elif msg is not None:
                    index, pts, reason, seconds = msg
                    w.index = None
                    on_result(index, CloudResult(pts, reason, seconds))
                elif not w.process.is_alive():
                    if w.index is not None:
                        on_result(w.index, CloudResult(None, w.death_reason()))
                    elif not w.ready:
                        failed_starts += 1
                        if failed_starts > 3:
                            raise RuntimeError(f"cloud workers die on start-up "
                                               f"({w.death_reason()})")
                    retire(w)
                elif w.index is not None and timeout and now - w.since > timeout:
                    on_result(w.index, CloudResult(None, f"timeout after {timeout:g}s", timeout))
                    retire(w)
                elif not w.ready and now - w.since > STARTUP_TIMEOUT_S:
                    raise RuntimeError(f"a cloud worker did not start in {STARTUP_TIMEOUT_S:g}s")
    finally:
        for w in pool:
            w.stop()


# --- the public entry ----------------------------------------------------------------------

def _payload(item: CloudItem) -> Any:
    if isinstance(item, (str, os.PathLike)):
        return os.fspath(item)
    return canonical_vector(item)


def sample_clouds(items: Sequence[CloudItem] | Mapping[str, CloudItem], n_points: int = 2000,
                  seed: int = 0, workers: int | None = None, timeout: float | None = 30.0,
                  cache_dir: str | os.PathLike | None = None, progress: bool = False,
                  job: CloudJob = build_and_sample, context: str = "forkserver",
                  description: str = "solids + points", time_limit: float | None = None):
    """Point clouds of many models, each built and sampled in a worker process.

    ``items``: a sequence of vectors / paths (results come back as a list in input order) or a
    mapping id -> item (a dict keyed by id, in the mapping's order). ``n_points`` points per
    model, sampled with ``seed`` (the same seed for every model). ``workers``: processes
    (None: all cores; 0: inline, no isolation). ``timeout``: seconds per model (None: no
    limit). ``cache_dir``: where to keep clouds between runs (None: no cache). ``progress``: a
    Rich progress bar. ``job``: what a worker does with one item (default
    :func:`build_and_sample`; tests inject others). ``time_limit``: seconds for them all
    (:func:`run_jobs`; items it leaves undone are not cached). Returns :class:`CloudResult` s;
    never raises for one bad model.
    """
    keyed = isinstance(items, Mapping)
    ids = list(items.keys()) if keyed else None
    seq = list(items.values()) if keyed else list(items)
    results: list[CloudResult | None] = [None] * len(seq)
    cache = CloudCache(cache_dir) if cache_dir is not None else None
    # Items with the same content are one task (a prediction equal to its ground truth).
    groups: dict[str, list[int]] = {}
    for i, item in enumerate(seq):
        try:
            key = cloud_key(item, n_points, seed, job)
        except OSError as e:               # an unreadable input file: that model's failure
            results[i] = CloudResult(None, f"cannot read {item}: {e.strerror or e}")
            continue
        groups.setdefault(key, []).append(i)
    todo: list[str] = []
    for key, members in groups.items():
        hit = cache.get(key, n_points) if cache is not None else None
        if hit is None:
            todo.append(key)
        for i in members:
            results[i] = hit

    n_invalid = sum(not r.valid for r in results if r is not None)
    with progress_bar(description, len(seq), enabled=progress,
                      completed=sum(r is not None for r in results),
                      counters={"invalid": n_invalid}) as update:

        def done(j: int, result: CloudResult) -> None:
            nonlocal n_invalid
            key = todo[j]
            members = groups[key]
            for i in members:
                results[i] = result
            if cache is not None and _cacheable(result):
                cache.put(key, result)
            n_invalid += len(members) * (not result.valid)
            update(advance=len(members), invalid=n_invalid)

        run_jobs([_payload(seq[groups[key][0]]) for key in todo], job, n_points, seed,
                 default_workers() if workers is None else workers, timeout, done, context,
                 time_limit)
    assert all(r is not None for r in results)
    return dict(zip(ids, results)) if keyed else results


def summarize(results: Sequence[CloudResult] | Mapping[str, CloudResult]) -> dict[str, Any]:
    """Totals of a run: models, valid, invalid, cached, worker seconds, failures by class."""
    rs = list(results.values()) if isinstance(results, Mapping) else list(results)
    by_class: dict[str, int] = {}
    for r in rs:
        if not r.valid:
            c = failure_class(r.reason or "")
            by_class[c] = by_class.get(c, 0) + 1
    return {"models": len(rs), "valid": sum(r.valid for r in rs),
            "invalid": sum(not r.valid for r in rs), "cached": sum(r.cached for r in rs),
            "worker_seconds": float(sum(r.seconds for r in rs)),
            "failures": dict(sorted(by_class.items(), key=lambda kv: -kv[1]))}
