"""Procedural models mixed into a real training split (``data.mix``): a lever for small real
data.

Why: on ``cad_json/0001`` (1,266 real training models) the autoencoder memorises its training
set (100.00 / 99.86 ACC on it after 15 minutes, against 93.10 / 77.78 on the test
ids). The project's generator can add models that no budget sees twice: the pool of
:mod:`deepcad_lit.data.stream`, 65,536 vectors that ``data=procedural``'s stream already
made on this machine. Whether they help on real test models is a lever row to measure, not
assumed here.

What an epoch is, with ``data.mix.share: S`` (0 < S < 1):

- every real training model once (as today), plus ``round(n_real x S / (1 - S))``
  procedural ones (:func:`procedural_per_epoch`), so a share S of the epoch's samples is
  procedural: 1,266 real models at S = 0.5 have 1,266 procedural ones beside them, at S =
  0.25 422. The epoch is longer than today's by that much (validation, checkpoints and a
  time budget follow the epochs as they are).
- The procedural models are positions ``e x n_proc .. (e + 1) x n_proc`` of the stream's
  endless sequence of passes over the pool (:class:`~deepcad_lit.data.stream.StreamSampler`,
  each pass a permutation drawn from the training seed), so none repeats before the pool is
  used up (65,536 / 1,266: 51 epochs at S = 0.5).
- The two are shuffled together by a permutation drawn from ``(seed, epoch)``; so are the
  item seeds of augmentation. A training seed reproduces the mix, another gives another;
  a resumed run (Lightning's ``set_epoch``) goes on where it was (:class:`MixSampler`).

The pool is the stream's (:func:`~deepcad_lit.data.stream.ensure_pool`): by default
``<paths.data_dir>/procedural/stream/seed0-vectors/pool_65536.h5``, the very file of
``data=procedural``'s stream when the pool options match, made on first use
(``prepare_data``, about 2 minutes on 2 cores, outside any budget) where it is absent.
Pool models whose vector equals a validation or test vector of the real split are left out
(:func:`~deepcad_lit.data.stream.excluded_ids`); their ids (``stream<s>/IIIIIIII``) are never
a split's. Validation and test stay the real fixed splits; ``dataloader("train")`` (latents,
train-set scoring) stays the real training split alone: only the training loop mixes.

The same frame and format: a real DeepCAD JSON model (``task=convert``, the conversion of
``data=shared0001``) and a pool model both become a vector through the same code,
:func:`deepcad_lit.cad.json_io.parse_json` then ``CADSequence.to_vector("release")``: scaled
by 0.75 / max |bounding-box corner| (no centring) into the paper's 2 x 2 x 2 cube with its
0.75 margin, then quantised to 256 levels (format.md section 3). The generator writes its
model as a DeepCAD JSON document whose ``properties.bounding_box`` plays the part of
Onshape's (vectors only: the analytic box of its extrusions, larger than the solid's in 2.3%
of models; ``data.mix.checked: true`` takes the solid's, as the fixed procedural data does).
The release's own ``cad_vec`` (``data=deepcad``) follows the same convention. On 1,200
models of each (the converted cad_json/0001, the pool), the extrusion rows agree: 5 / 50 /
95% of the sketch position p_x are levels 32 / 104 / 176 (real) and 32 / 125 / 178 (pool),
of the sketch size s 5 / 65 / 192 and 4 / 82 / 192.

Items are today's: each half is a :class:`~deepcad_lit.data.dataset.CADVectorDataset` with the
DataModule's representation, and, with ``data.augment``, its augmenter, which mixes an item
with another of its own half (a real model with real ones, a procedural one with pool
models); the collate is the same.

The options (``data.mix``, ``conf/data/deepcad.yaml``): ``share`` (null: off), ``pool``
(65,536 models), ``seed`` (the pool's seed, 0: the stream's pool; not the training seed),
``checked`` (false: vectors only), ``root`` (the procedural data's root, whose ``stream/``
holds the pool), ``folder`` (null: ``root/stream/seed<seed>-<checked|vectors>``), ``workers``
(null: all cores, when the pool is made).

Point clouds: ``points.mix``
----------------------------

``data.mix`` is off with point clouds (its pool has no solids). The point-cloud encoder has
its own mix, ``points.mix`` (``task=train_pc2cad``'s ``points``): the same epoch (every real
training cloud once, plus :func:`procedural_per_epoch` pool models, shuffled together by
:class:`MixSampler`), the same exclusion of validation and test vectors, a pool of its own
(:func:`ensure_cloud_pool`). Why a group of its own rather than ``data.mix``: a model of this
pool costs a solid and a sampling (up to ~0.1 s with the workers' overhead, an estimate not
measured here, against a vector's 4 ms), so it wants a smaller default pool (8,192 models:
at most ~7 minutes on 2 cores, ~1.6 GB of clouds at 8,192 points; ``data.mix``'s 65,536
vectors take 2 minutes), checked models, and a cloud cache; and ``data.mix`` is an
autoencoder lever that a point-cloud row should not turn on by the same key. Its keys
(:data:`CLOUD_MIX_DEFAULTS`):

- ``share`` (null: off), ``pool``, ``seed``, ``root``, ``folder``: as ``data.mix``'s;
- ``checked`` (true): each model drawn as the fixed procedural data's are (its solid built
  and checked, its vector normalised by the solid's box, as a real model's is by Onshape's:
  an unchecked model's analytic box is larger than its solid in 2.3% of draws, which shrinks
  the vector that z encodes but not the framed cloud); 11 ms a model against 4 ms, small
  beside the cloud's solid and sampling;
- ``cache`` (null: ``<pool folder>/points_vec_<n>.h5``): the pool's clouds.

The clouds (:func:`ensure_cloud_pool`): each pool vector's solid (``points.source=vec``'s
build: the vector the target z encodes is the shape the cloud samples) sampled with normals
into a point cache of :mod:`deepcad_lit.data.pointclouds` -- ``points.n`` points, sampling
seed ``points.seed``, ``points.workers`` processes, ``points.timeout`` seconds a model --
made once before training (``prepare_data``, outside any time budget), written atomically,
resumable, and only read by later runs. One cache per pool folder and ``n`` serves every
pool size (a larger pool samples only the models it lacks). A model whose solid cannot be
built or sampled in ``points.timeout`` seconds is recorded as failed (a timeout or a worker
crash too, unlike a real model's: a rerun samples nothing, so two runs side by side only
read the cache) and left out of the mix, counted in the log; it never stops the run. The training clouds of both halves
go through the same :class:`~deepcad_lit.data.pointclouds.CloudPerturbation` (subset, noise,
scan-like corruptions, the frame ``points.frame``).

The targets: the pc2cad module's target is the frozen autoencoder's z of the batch's vectors,
computed in the training step and memoised by id (``PointCloudEncoderModule.target``,
:mod:`deepcad_lit.lit.pc2cad`): a pool model is encoded the first time it is drawn, by the
very autoencoder and code that encode the real models, and never again in that run. Not a
cache on disk: an encoder pass is small beside a PointNet++ step (the recipe's autoencoder,
128 wide with 2 encoder blocks, against a step of ~1.9 s at batch 32), paid once a model a
run, and a file would need the autoencoder's hash in its key and a second path for targets.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import Dataset, Sampler

from deepcad_lit.progress import progress_bar

from .options import with_defaults
from .pointclouds import build_point_cache, cache_path
from .store import PackedStore
from .stream import StreamSampler, ensure_pool, pool_folder, pool_path

#: the third word of the mix's shuffle seed, so it is not the real split's own order
MIX_SPACE = 0x4D495831
#: the pool of ``data=procedural``'s stream (``default_pool(2000)``)
MIX_POOL = 65536

MIX_DEFAULTS: dict[str, Any] = {"share": None, "pool": MIX_POOL, "seed": 0, "checked": False,
                                "root": None, "folder": None, "workers": None}

#: the pool of ``points.mix``: 8,192 models, ~7 minutes of solids and clouds on 2 cores
CLOUD_MIX_POOL = 8192
#: ``points.mix``'s keys (module doc); the sampling's workers and timeout are ``points``'
CLOUD_MIX_DEFAULTS: dict[str, Any] = {"share": None, "pool": CLOUD_MIX_POOL, "seed": 0,
                                      "checked": True, "root": None, "folder": None,
                                      "cache": None}


def mix_options(mix: Mapping | None, defaults: Mapping[str, Any] = MIX_DEFAULTS,
                option: str = "data.mix") -> dict | None:
    """The mix options (``option``: ``data.mix``, or ``points.mix`` with
    :data:`CLOUD_MIX_DEFAULTS`) with their defaults filled in; None when the mix is off
    (None, or ``share`` null or 0). Raises ValueError on an unknown key, a share outside
    (0, 1), or no place for the pool (neither ``root`` nor ``folder``)."""
    if mix is None or mix is False:
        return None
    opts = with_defaults(defaults, mix, f"{option} options")
    if not opts["share"]:
        return None
    share = float(opts["share"])
    if not 0.0 < share < 1.0:
        raise ValueError(f"{option}.share={opts['share']}: expected the procedural share of an "
                         "epoch, 0 < share < 1 (null: no mix)")
    opts["share"] = share
    if int(opts["pool"]) < 1:
        raise ValueError(f"{option}.pool={opts['pool']}: expected at least 1 model")
    if not opts["root"] and not opts["folder"]:
        raise ValueError(f"{option} needs root (the procedural data's root, whose stream/ holds "
                         "the pool) or folder (the pool's own folder)")
    return opts


def mix_pool_path(opts: Mapping[str, Any]) -> Path:
    """The packed pool of mix options ``opts`` (``data.mix``'s or ``points.mix``'s):
    ``folder``, else the stream's folder of its seed and kind under ``root``."""
    folder = opts.get("folder") or pool_folder(opts["root"], int(opts.get("seed", 0)),
                                               bool(opts.get("checked", False)))
    return pool_path(folder, int(opts.get("pool") or 0))


def cloud_pool_cache(opts: Mapping[str, Any], n_points: int) -> Path:
    """The clouds of ``points.mix``'s pool: ``cache``, else ``points_vec_<n>.h5`` beside the
    pool's vectors (one file for every pool size of that folder)."""
    if opts.get("cache"):
        return Path(opts["cache"])
    return cache_path(mix_pool_path(opts).parent, "vec", n_points)


def ensure_cloud_pool(opts: Mapping[str, Any], n_points: int, seed: int = 0,
                      workers: int | None = None, timeout: float | None = 60.0,
                      progress: bool = False) -> tuple[Path, Path]:
    """``points.mix``'s pool made where absent (module doc): its vectors
    (:func:`~deepcad_lit.data.stream.ensure_pool`, resumable) and their clouds
    (:func:`~deepcad_lit.data.pointclouds.build_point_cache`, resumable, atomic; only what
    the cache lacks is sampled, a model that fails or times out is recorded and left out). ``n_points``,
    ``seed``, ``workers``, ``timeout``: the sampling's (``points``' keys). Returns the paths
    of the vectors and of the clouds."""
    vectors = mix_pool_path(opts)
    if not vectors.is_file():
        with progress_bar("points.mix pool models", None, enabled=progress) as update:
            def advance(done: int, total: int) -> None:
                update(completed=done, total=total)
            ensure_pool(vectors.parent, int(opts["pool"]), int(opts["seed"]),
                        bool(opts["checked"]), workers, progress=advance)
    store = PackedStore(vectors)
    clouds = cloud_pool_cache(opts, n_points)
    build_point_cache(clouds, {mid: store.get(mid) for mid in store.ids}, n_points=n_points,
                      source="vec", seed=seed, workers=workers, timeout=timeout,
                      progress=progress, retry_unfinished=False)
    return vectors, clouds


def procedural_per_epoch(n_real: int, share: float) -> int:
    """Procedural samples an epoch beside ``n_real`` real ones, so that ``share`` of the
    epoch is procedural.

    >>> [procedural_per_epoch(1266, share) for share in (0.5, 0.25, 0.8)]
    [1266, 422, 5064]
    """
    return int(round(n_real * share / (1.0 - share)))


class MixDataset(Dataset):
    """``real`` then ``procedural`` as one dataset: index ``i < len(real)`` is ``real[i]``,
    else ``procedural[i - len(real)]``; a key ``(i, item_seed)`` keeps its seed (what the
    two :class:`~deepcad_lit.data.dataset.CADVectorDataset` take)."""

    def __init__(self, real: Dataset, procedural: Dataset):
        self.real, self.procedural = real, procedural
        self.n_real = len(real)

    def __len__(self) -> int:
        return self.n_real + len(self.procedural)

    @property
    def augmenter(self):
        """The real half's augmenter (both halves have one, or neither)."""
        return getattr(self.real, "augmenter", None)

    @property
    def random_points(self) -> bool:
        """Whether the real half's clouds are drawn anew each epoch (``points.mix``: both
        halves go through the same perturbation)."""
        return bool(getattr(self.real, "random_points", False))

    def __getitem__(self, key: int | tuple[int, int]) -> dict | None:
        index, item_seed = key if isinstance(key, tuple) else (key, None)
        if index < self.n_real:
            part, i = self.real, index
        else:
            part, i = self.procedural, index - self.n_real
        return part[i if item_seed is None else (i, item_seed)]


class MixSampler(Sampler):
    """An epoch of the mix as indices into a :class:`MixDataset` (module doc): every real
    index ``0 .. n_real - 1`` once and ``n_proc`` pool indices (``n_real + j``, ``j`` from a
    :class:`~deepcad_lit.data.stream.StreamSampler` over ``n_pool``), shuffled together by a
    permutation of ``(seed, epoch)``; as ``(index, item_seed)`` pairs if ``item_seeds``.

    Lightning calls :meth:`set_epoch` before each epoch; without it the epoch advances by one
    each time the sampler is iterated (as :class:`~deepcad_lit.data.dataset.SeededSampler`).
    """

    def __init__(self, n_real: int, n_pool: int, n_proc: int, seed: int = 0,
                 item_seeds: bool = False):
        if n_real < 1 or n_proc < 0:
            raise ValueError(f"a mix of {n_real} real and {n_proc} procedural models an epoch: "
                             "expected at least 1 real")
        self.n_real, self.n_proc, self.seed, self.item_seeds = n_real, n_proc, seed, item_seeds
        self.stream = StreamSampler(n_pool, n_proc, seed=seed) if n_proc else None
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n_real + self.n_proc

    def _rng(self, epoch: int) -> np.random.Generator:
        return np.random.default_rng([int(self.seed), int(epoch), MIX_SPACE])

    def indices(self, epoch: int) -> np.ndarray:
        """The :class:`MixDataset` indices of epoch ``epoch``, in their order."""
        items = np.arange(self.n_real, dtype=np.int64)
        if self.stream is not None:
            items = np.concatenate([items, self.n_real + self.stream.indices(epoch)])
        return items[self._rng(epoch).permutation(len(items))]

    def __iter__(self) -> Iterator[int | tuple[int, int]]:
        epoch = self.epoch
        self.epoch += 1
        order = self.indices(epoch).tolist()
        if not self.item_seeds:
            return iter(order)
        rng = self._rng(epoch)
        rng.permutation(len(order))              # the order's draw, then the item seeds
        return iter(zip(order, rng.integers(0, 2**63 - 1, len(order)).tolist()))


__all__ = ["MIX_DEFAULTS", "MIX_POOL", "CLOUD_MIX_DEFAULTS", "CLOUD_MIX_POOL", "mix_options",
           "mix_pool_path", "cloud_pool_cache", "ensure_cloud_pool", "procedural_per_epoch",
           "MixDataset", "MixSampler"]
