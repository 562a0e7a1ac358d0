"""The built-in data as a stream: training models drawn from a pool far larger than one budget
sees, made ahead of time, so that a short training sees few models twice.

Why a pool, made ahead of time (``benchmarks/procedural.py --rates-only --checked 1000
--unchecked 5000 --pool 16384``, and ``--pool 65536 --pool-kind vectors``, through
``../shared/bin/heavy``; the project's 2-core Intel Xeon; one process unless said):

- The main job's autoencoder stage makes ~500-1000 steps of batch 64 in 5.4 minutes, 30k-60k
  samples; the fixed split has 1,800 training models, seen ~17-30 times each.
- Checked, as the fixed data set's models are made (drawn, solid built and checked, its box
  the solid's): 11.1 ms a model (median 6.6, 90% 24 ms; 1.003 draws a model), 90 models/s.
  Vectors only (one draw, parsed and quantised with the analytic box, no solid): 4.3 ms
  (median 3.1; the draw 3.2, parse and ``to_vector`` 1.2), 230 models/s.
- Made while training, batch 64 costs 64 x 4.3 = 0.28 s of a core a step vectors only,
  0.71 s checked, against a step of ~0.7 s on both cores (1.4 core-seconds; the main job's
  470 steps in 5.4 minutes): a DataLoader worker would take 20-50% more CPU from
  torch's two threads on the same two cores. Made before
  the budget's clock starts (``prepare_data``, on first use) and kept on disk, it costs the
  budget nothing and later runs nothing: 16,384 models took 31 s vectors only (525
  models/s on 2 worker processes) and 105 s checked (156/s), 1.5 MiB on disk either way
  (gzip). The default pool, 65,536 vectors only, took 119 s (551 models/s; 4.9 MiB) and
  opens, the held-out vectors left out, in 1.4 s; checked it would take ~7 minutes. Once
  per machine. Those figures are the generator at 5cb175c; since, the same models come 2.8x
  faster (``benchmarks/first_use.py --old 5cb175c``, AMD EPYC, 2 cores: the default pool in
  89 s against 249 s, the same ids and vectors; ``benchmarks/results/main_job/
  first_use_speed.json``).
- Unchecked vectors are fit to train on: of 5,000 draws, 0.12% fail the check
  (disconnected: 5, BRepCheck invalid: 1), and 2.3% are normalised by a box larger than
  their solid's (the analytic union of the additive extrusions' boxes: a cut through the
  extreme, a cylinder on an oblique plane; at most 3x). Quantised, that changes only their
  extrusion rows (origin, sketch size, extents; the profiles are in their own sketch
  frame): 0.38% of rows and 0.48% of used parameters differ from the checked vector, by up
  to 112 levels in those few. So the pool is vectors only by default (``checked: false``);
  ``checked: true`` makes exactly the fixed data set's kind of model, at 2.6x the cost.

What it is:

- **The pool** (:func:`ensure_pool`): ``pool`` models of the generator in a seed space of its
  own: model ``i`` of pool seed ``s`` comes from ``SeedSequence([s, i, STREAM_SPACE])``,
  which no model of the fixed data set (``SeedSequence([seed, i])``, a 2-word entropy that
  numpy pads with zeros) can have, as ``STREAM_SPACE`` is not 0. Its ids are
  ``stream<s>/IIIIIIII``, never a split's ``XXXX/ID``. Made in shards of
  :data:`SHARD` models by worker processes (all cores; the same files whatever their number),
  each shard written atomically, resumable (a killed run keeps its shards), then packed into
  one store (``pool_<n>.h5``, the packed format of :mod:`deepcad_lit.data.store`).
  A larger pool of the same seed reuses the smaller one's full shards. It lives in
  ``<data root>/stream/seed<s>-<checked|vectors>/``, so every later run on the machine reads it.
- **The exclusion** (:func:`excluded_ids`): the generator makes the same simple model now and
  then (8 repeats among the fixed 2,000; 47 models of the pool of 65,536 repeat one of 200
  fixed models), so pool models whose vector equals a validation or test vector are left
  out of the stream, at set-up (the DataModule logs how many).
- **The order** (:class:`StreamSampler`): an endless sequence of passes over the pool, each
  a permutation drawn from (training ``seed``, pass); epoch ``e`` is positions
  ``e x epoch_size`` to ``(e + 1) x epoch_size`` of it. So the training seed and the sample's
  index decide each model: a seed reproduces the stream, another seed gives another order,
  a resumed run (Lightning sets the epoch) goes on where it was, and no model repeats
  before the whole pool has been seen. ``epoch_size`` (default: the fixed training split's
  size) keeps an epoch as long as today's, so validation, the time budget and checkpoints
  run at the same cadence.
- **The batches** are today's: the same :class:`~deepcad_lit.data.dataset.CADVectorDataset`
  over the pool's store, the same representation conversion, augmentation and collate.

The DataModule option (``data.stream``, ``conf/data/procedural.yaml``) and its keys:
``enabled`` (false), ``pool`` (models), ``seed`` (the pool's seed, not the training seed),
``checked``, ``epoch_size`` (null: the training split's size), ``workers`` (null: all cores),
``folder`` (null: under the data root). Only the training loop reads the stream
(``train_dataloader``); the fixed training split stays what ``dataloader("train")``,
latents and train-set scoring read. Point clouds need solids and are not streamed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import Sampler

from deepcad_lit.cad.atomic import TMP_PREFIX, write_text
from deepcad_lit.cad.errors import CADError, InvalidSolidError
from deepcad_lit.cad.json_io import parse_json
from deepcad_lit.machine import unpin, usable_cores

from .convert import pack_vectors
from .options import with_defaults
from .store import PackedStore, VectorStore

log = logging.getLogger(__name__)

#: the third word of a pool model's seed: not 0, so no 2-word seed of the fixed data matches
STREAM_SPACE = 0x5354524D
#: models per shard file (the unit of work and of resuming)
SHARD = 512
POOL_DIR = "stream"
META_NAME = "stream.json"
REPORT_NAME = "stream_report.json"

STREAM_DEFAULTS: dict[str, Any] = {"enabled": False, "pool": None, "seed": 0, "checked": False,
                                   "epoch_size": None, "workers": None, "folder": None}


def stream_options(stream: Mapping | bool | None) -> dict | None:
    """The stream options with their defaults filled in; None when the stream is off
    (None, False, or ``enabled: false``). ``True`` is the defaults, enabled."""
    if stream is None or stream is False:
        return None
    if stream is True:
        stream = {"enabled": True}
    opts = with_defaults(STREAM_DEFAULTS, stream, "data.stream options")
    if not opts["enabled"]:
        return None
    if opts["pool"] is not None and int(opts["pool"]) < 1:
        raise ValueError(f"data.stream.pool={opts['pool']}: expected at least 1 model")
    if opts["epoch_size"] is not None and int(opts["epoch_size"]) < 1:
        raise ValueError(f"data.stream.epoch_size={opts['epoch_size']}: expected >= 1 or null")
    return opts


#: the pool's default size: this many times the fixed data set's models, rounded up to a power
#: of two (65,536 for the built-in 2,000; a test's 48 models get 2,048)
POOL_PER_MODEL = 32


def default_pool(n_models: int) -> int:
    """The pool of ``data.stream.pool: null``: the smallest power of two at least
    :data:`POOL_PER_MODEL` times the data set's ``n_models`` (at least 512).

    >>> default_pool(2000), default_pool(48), default_pool(1)
    (65536, 2048, 512)
    """
    want = max(512, POOL_PER_MODEL * int(n_models))
    return 1 << (want - 1).bit_length()


def stream_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of pool model ``index`` of pool seed ``seed`` (module doc)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), STREAM_SPACE]))


def stream_id(seed: int, index: int) -> str:
    """``stream<seed>/IIIIIIII``: never an id of a split (``XXXX/ID``)."""
    return f"stream{int(seed)}/{int(index):08d}"


def make_vector(seed: int, index: int, checked: bool = False
                ) -> tuple[np.ndarray, int, list[str]]:
    """Pool model ``index``: its release vector, the draws it took and why the others failed.

    ``checked``: as the fixed data set makes its models
    (:func:`~deepcad_lit.data.procedural.draw_model`: its solid built and checked, its box
    the solid's); else draws of :func:`~deepcad_lit.data.procedural.sample_model` (the
    analytic box) until one parses and converts within the format's limits.
    Raises InvalidSolidError if no draw of ``MAX_TRIES`` passes."""
    from .procedural import MAX_TRIES, draw_model, sample_model

    rng, name = stream_rng(seed, index), stream_id(seed, index)
    if checked:
        draw = draw_model(rng, name=name)
        return parse_json(draw.doc, name).to_vector("release"), draw.tries, draw.rejected
    rejected: list[str] = []
    for tries in range(1, MAX_TRIES + 1):
        try:
            return parse_json(sample_model(rng), name).to_vector("release"), tries, rejected
        except CADError as e:
            rejected.append(e.reason)
    raise InvalidSolidError(f"no model within the limits in {MAX_TRIES} draws", name)


def _shard_name(start: int, stop: int) -> str:
    return f"shard_{start:08d}_{stop:08d}.h5"


def make_shard(folder: str | os.PathLike, seed: int, start: int, stop: int,
               checked: bool) -> dict[str, Any]:
    """Models ``start .. stop - 1`` into ``folder``'s shard file (atomic; kept if present).
    A model that fails every draw is left out (its error counted). Returns the shard's
    report: models, draws, rejection reasons, failures, seconds."""
    path = Path(folder) / _shard_name(start, stop)
    if path.is_file():
        return {"start": start, "stop": stop, "resumed": True}
    t0 = time.perf_counter()
    ids, vecs, draws, reasons, failures = [], [], 0, Counter(), {}
    for i in range(start, stop):
        try:
            vec, tries, rejected = make_vector(seed, i, checked)
        except CADError as e:
            failures[stream_id(seed, i)] = str(e)
            continue
        ids.append(stream_id(seed, i))
        vecs.append(vec)
        draws += tries
        reasons.update(r.split(":", 1)[0].split(" (", 1)[0].strip() for r in rejected)
    pack_vectors(path, ids, vecs, {"seed": int(seed), "checked": int(checked)},
                 compression="gzip")
    return {"start": start, "stop": stop, "resumed": False, "models": len(ids),
            "draws": draws, "rejections": dict(reasons), "failures": failures,
            "seconds": time.perf_counter() - t0}


def _shard_job(args: tuple) -> dict[str, Any]:
    return make_shard(*args)


def _workers(workers: int | None) -> int:
    # all the cores: those this process had before a training pinned its torch threads
    return max(1, int(workers)) if workers is not None else usable_cores()


def pool_folder(root: str | os.PathLike, seed: int, checked: bool) -> Path:
    """Where the pool of ``seed`` lives under a data root."""
    return Path(root) / POOL_DIR / f"seed{int(seed)}-{'checked' if checked else 'vectors'}"


def pool_path(folder: str | os.PathLike, n: int) -> Path:
    """The packed pool of ``n`` models in ``folder``."""
    return Path(folder) / f"pool_{int(n)}.h5"


def pool_identity(path: str | os.PathLike) -> str:
    """What decides the models of the pool file ``path``: its folder's ``stream.json`` (the
    generator's version, the pool's seed and kind, the shard size, the seed space, the reading
    of extents), as canonical JSON; model ``i`` of two pools of one identity is the same
    (a cache of something computed from the pool's models keys on it). A folder without
    it (a pool not made by :func:`ensure_pool`): the file's resolved path."""
    meta = Path(path).parent / META_NAME
    try:
        return json.dumps(json.loads(meta.read_text()), sort_keys=True)
    except (OSError, ValueError):
        return f"path:{Path(path).resolve()}"


def ensure_pool(folder: str | os.PathLike, n: int, seed: int = 0, checked: bool = False,
                workers: int | None = None,
                progress: Callable[[int, int], None] | None = None,
                shard: int = SHARD) -> Path:
    """The packed pool of ``n`` models of pool seed ``seed`` in ``folder``: made if absent
    (module doc), in shards of ``shard`` models, else read as it is. A folder of another
    kind (seed, checked, shard size, generator version or reading of extents) is refused
    (ValueError). Returns the pool's path."""
    from .procedural import GENERATOR_VERSION, extent_semantics

    folder = Path(folder)
    dest = pool_path(folder, n)
    meta = {"generator_version": GENERATOR_VERSION, "seed": int(seed), "checked": bool(checked),
            "shard": int(shard), "space": STREAM_SPACE, "extents": extent_semantics()}
    folder.mkdir(parents=True, exist_ok=True)
    meta_path = folder / META_NAME
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old != meta:
            raise ValueError(f"{folder} holds a stream pool of {old}, not {meta}: remove it, "
                             "or set data.stream.folder to another folder")
    else:
        write_text(meta_path, json.dumps(meta))
    if dest.is_file():
        return dest
    for stale in folder.glob(f"{TMP_PREFIX}*"):     # a killed writer's temporary file
        stale.unlink(missing_ok=True)
    jobs = [(str(folder), int(seed), a, min(a + shard, n), bool(checked))
            for a in range(0, n, shard)]
    workers = min(_workers(workers), len(jobs))
    log.info("making the stream's pool: %d models of seed %d (%s) into %s, %d workers",
             n, seed, "checked" if checked else "vectors only", folder, workers)
    t0 = time.perf_counter()
    reports: list[dict] = []

    def done(r: dict) -> None:
        reports.append(r)
        if progress is not None:
            progress(sum(x["stop"] - x["start"] for x in reports), n)

    if progress is not None:
        progress(0, n)                  # the bar knows its length before the first shard
    if workers <= 1:
        for job in jobs:
            done(_shard_job(job))
    else:
        import multiprocessing as mp
        ctx = mp.get_context("forkserver")     # not fork: the caller may hold torch's threads
        ctx.set_forkserver_preload(["deepcad_lit.data.procedural"])
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=unpin) as pool:
            for r in pool.map(_shard_job, jobs):
                done(r)
    seconds = time.perf_counter() - t0
    _pack_pool(dest, [folder / _shard_name(j[2], j[3]) for j in jobs],
               {"seed": int(seed), "checked": int(checked), "n": int(n)})
    made = [r for r in reports if not r["resumed"]]
    n_made = sum(r["models"] for r in made)
    report = {"n": n, "seed": int(seed), "checked": bool(checked), "workers": workers,
              "seconds": seconds, "made": n_made,
              "models_per_s": n_made / seconds if n_made and seconds > 0 else None,
              "resumed_shards": len(reports) - len(made),
              "draws": sum(r["draws"] for r in made),
              "rejections": dict(sum((Counter(r["rejections"]) for r in made), Counter())),
              "failures": {k: v for r in made for k, v in r["failures"].items()}}
    write_text(folder / REPORT_NAME, json.dumps(report, indent=1))
    log.info("stream pool: %d models in %.1f s (%s models/s), %d shards resumed -> %s",
             n_made, seconds, f"{report['models_per_s']:.1f}" if report["models_per_s"]
             else "-", report["resumed_shards"], dest)
    return dest


def _pack_pool(dest: Path, shards: list[Path], attrs: dict) -> None:
    """The shards' vectors, in order, as one packed store (atomic)."""
    ids: list[str] = []
    vecs: list[np.ndarray] = []
    for path in shards:
        store = PackedStore(path)
        ids += store.ids
        vecs += [store.get(mid) for mid in store.ids]
    pack_vectors(dest, ids, vecs, attrs, compression="gzip")


def vector_key(vec: np.ndarray) -> bytes:
    """A vector's identity (its rows, int64), for comparing vectors of two stores."""
    return hashlib.sha1(np.ascontiguousarray(np.asarray(vec, dtype=np.int64)).tobytes()).digest()


def excluded_ids(pool: VectorStore, others: Iterable[np.ndarray]) -> list[str]:
    """The pool's ids whose vector equals one of ``others`` (the validation and test
    vectors)."""
    forbidden = {vector_key(v) for v in others}
    if not forbidden:
        return []
    return [mid for mid in pool.ids if vector_key(pool.get(mid)) in forbidden]


class StreamSampler(Sampler):
    """``epoch_size`` indices into a pool of ``n`` a epoch: epoch ``e`` is positions
    ``e x epoch_size ..`` of an endless sequence of passes, pass ``j`` a permutation of the
    pool drawn from ``(seed, j)`` (module doc). As ``(index, item_seed)`` pairs if
    ``item_seeds`` (augmentation), the seeds drawn from ``(seed, epoch)``.

    Lightning calls :meth:`set_epoch` before each epoch; without it the epoch advances by one
    each time the sampler is iterated (as :class:`~deepcad_lit.data.dataset.SeededSampler`).
    """

    def __init__(self, n: int, epoch_size: int, seed: int = 0, item_seeds: bool = False):
        if n < 1 or epoch_size < 1:
            raise ValueError(f"a stream of {n} models, {epoch_size} an epoch: expected >= 1")
        self.n, self.epoch_size, self.seed, self.item_seeds = n, epoch_size, seed, item_seeds
        self.epoch = 0
        self._passes: dict[int, np.ndarray] = {}

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.epoch_size

    def _pass(self, j: int) -> np.ndarray:
        if j not in self._passes:
            if len(self._passes) > 2:               # an epoch spans at most a few passes
                self._passes.pop(min(self._passes))
            rng = np.random.default_rng(np.random.SeedSequence([int(self.seed), int(j),
                                                                STREAM_SPACE]))
            self._passes[j] = rng.permutation(self.n)
        return self._passes[j]

    def indices(self, epoch: int) -> np.ndarray:
        """The pool indices of epoch ``epoch``."""
        positions = epoch * self.epoch_size + np.arange(self.epoch_size, dtype=np.int64)
        out = np.empty(self.epoch_size, dtype=np.int64)
        for j in np.unique(positions // self.n):
            at = positions // self.n == j
            out[at] = self._pass(int(j))[positions[at] % self.n]
        return out

    def __iter__(self) -> Iterator[int | tuple[int, int]]:
        epoch = self.epoch
        self.epoch += 1
        order = self.indices(epoch).tolist()
        if not self.item_seeds:
            return iter(order)
        seeds = np.random.default_rng([int(self.seed), int(epoch), 1]).integers(
            0, 2**63 - 1, self.epoch_size)
        return iter(zip(order, seeds.tolist()))


__all__ = ["STREAM_SPACE", "STREAM_DEFAULTS", "SHARD", "stream_options", "stream_rng",
           "stream_id", "make_vector", "make_shard", "ensure_pool", "pool_folder", "pool_path",
           "pool_identity", "excluded_ids", "vector_key", "StreamSampler"]
