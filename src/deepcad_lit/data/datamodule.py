"""The LightningDataModule of CAD vectors: a store, the official split, batches of the contract.

``root`` is a data folder: the release's own download (``cad_vec/`` +
``train_val_test_split.json``) works as it is; a packed ``vectors.h5`` there (what
``task=convert`` writes) is used instead of the tree when present. Batches: ``command``
(B, 60) int64, ``args`` (B, 60, n_args) int64 with -1 unused (float32 for a non-quantised
representation), ``id`` list[str].

Ids of the split that the store lacks (the release's split lists some models its own filters
dropped; a partial download lacks folders) are dropped, their count logged and kept in
:attr:`CADDataModule.dropped`. An unreadable vector is left out of its batch
(:mod:`deepcad_lit.data.dataset`).

Data made on first use (:meth:`CADDataModule.prepare_data`, rank 0 only):

- ``convert_from=DIR``: a DeepCAD JSON tree converted into ``root`` by
  :func:`deepcad_lit.data.convert.convert_tree` (resumable) unless ``root/report.json`` shows a
  finished conversion.
- ``generate={n, seed, workers}``: the project's procedural data written into ``root`` by
  :func:`deepcad_lit.data.procedural.generate_dataset` (resumable) unless its split file
  exists and its ``generate_report.json`` shows the same ``n``, then packed.
- ``points={...}`` (off by default): point clouds of every selected id of the three splits,
  sampled into one cache beside the vectors (:mod:`deepcad_lit.data.pointclouds`; computed
  once, resumable, atomic, in the DeepCAD normalised frame), and batches gain ``points``
  (B, n, 6) float32 (points then normals, in the frame ``points.frame`` names). Ids without
  a cloud (the kernel cannot build or sample their solid) are left out of their split,
  counted in :attr:`CADDataModule.dropped_points`.
- ``stream={enabled: true, ...}`` (with ``generate`` only; off by default): the training loop
  reads models of a pool of the procedural generator far larger than the training split, made
  on first use into ``root/stream/`` and kept (:mod:`deepcad_lit.data.stream`:
  why, the options, the order a seed gives). An epoch is as long as the training split;
  validation and test stay the fixed splits, whose vectors the stream leaves out. Only
  ``train_dataloader`` streams: ``dataloader("train")`` stays the fixed split (latents,
  train-set scoring). With point clouds the stream is off (it has no solids), said in the log.
- ``mix={share: S, ...}`` (off by default; a real training split only, no ``generate``):
  the training loop reads the real training split plus procedural models of the stream's
  pool, a share S of each epoch (:mod:`deepcad_lit.data.mix`: why, what an epoch is, the
  options). The pool is made on first use where absent; validation and test stay the real
  splits, whose vectors the pool leaves out; ``dataloader("train")`` stays the real split.
  With point clouds the mix is off, said in the log: the point-cloud encoder's mix is
  ``points.mix`` (below).
- The pool either reads, less its validation and test vectors:
  :meth:`CADDataModule.training_pool` (the latent GAN's pool latents,
  ``task=train_lgan latents=pool``).

Point-cloud options (``points``, a mapping; every key optional):

- ``source``: ``json`` (default; the unquantised JSON shape, from ``json_root``) or ``vec``
  (the shape of the quantised vector);
- ``n`` (2048), ``seed`` (0): points per model and the sampling seed;
- ``noise`` (0.0): uniform noise in [-noise, noise] along the normal, every split (0.02 is
  the supplement's noisy setting); train draws anew each epoch, the other splits once;
- ``rotate`` (0.0 degrees), ``scale`` (0.0), ``anisotropic`` (0.0), ``jitter`` (0.0),
  ``noise_up_to`` (0.0): random rotation, isotropic / per-axis scaling, Gaussian jitter, noise
  along the normal of a random amplitude up to this, train split only
  (:func:`deepcad_lit.data.pointclouds.perturb_cloud`);
- ``density`` / ``density_contrast`` (0.0 / 10), ``missing_side`` / ``missing_side_angle``
  (0.0 / 90 degrees), ``hole`` / ``hole_radius`` (0.0 / 0.3 of the largest half-extent),
  ``misalign`` / ``misalign_degrees``, ``misalign_shift``, ``misalign_scale`` (0.0 / 3, 0.02,
  0.02): scan-like corruptions, train split only, each the probability that a cloud gets it
  (0: off) and its magnitude (:mod:`deepcad_lit.data.corrupt`: what each does, the count kept,
  where each sits against the frame);
- ``frame`` (``bbox``): the frame of the batches' clouds (:mod:`deepcad_lit.cad.frame`),
  applied to each cloud as drawn, every split: ``bbox`` its bounding box centred and its
  largest half-extent 0.75 (the frame ``task=pc2cad`` puts a scan into); ``dataset`` the
  cache's, the DeepCAD normalised frame (the clouds of encoders trained before the option);
  null: the default;
- ``subsample`` (null): draw this many of each cached cloud's ``n`` points (train: a new
  draw each epoch; the other splits: one fixed draw per model), e.g. ``n=8192
  subsample=2048``: a dense pool per model, so no two epochs see the same points;
- ``mix`` (null, or ``share`` null: off): procedural models mixed into the training clouds,
  a share of each epoch, their clouds sampled from their solids into a cache of their own
  made once in :meth:`~CADDataModule.prepare_data`, their targets the frozen autoencoder's z
  of their vectors (:mod:`deepcad_lit.data.mix`, "Point clouds": why, the keys, the costs);
  validation and test stay the real splits;
- ``cache``: the cache file (default ``root/points_<source>_<n>.h5``);
- ``json_root``: the JSON tree (default ``convert_from``, else ``root/cad_json``);
- ``workers`` (all cores), ``timeout`` (60 s a model), ``progress`` (true): the sampling.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

from deepcad_lit.cad.frame import BBOX, check_frame
from deepcad_lit.progress import progress_bar

from .augment import Augmenter
from .convert import REPORT_NAME, convert_tree, pack_tree
from .corrupt import ScanCorruption
from .dataset import CADVectorDataset, CollateVectors, SeededSampler, seed_worker
from .mix import (CLOUD_MIX_DEFAULTS, MixDataset, MixSampler, cloud_pool_cache,
                  ensure_cloud_pool, mix_options, mix_pool_path, procedural_per_epoch)
from .options import with_defaults
from .store import PACKED_NAME, PackedStore, VectorStore, open_store
from .stream import (StreamSampler, default_pool, ensure_pool, excluded_ids, pool_folder,
                     pool_path, stream_options)
from .variants import get_representation

log = logging.getLogger(__name__)

SPLIT_NAME = "train_val_test_split.json"
SPLITS = ("train", "validation", "test")
_STAGE_SPLITS = {"fit": ("train", "validation"), "validate": ("validation",),
                 "test": ("test",), "predict": ("test",), None: SPLITS}


def read_split(path: str | os.PathLike) -> dict[str, list[str]]:
    """``train_val_test_split.json`` as ``{train, validation, test: [ids]}``."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            split = json.load(f)
        return {name: [str(i) for i in split[name]] for name in SPLITS}
    except FileNotFoundError:
        raise FileNotFoundError(f"split file {path} does not exist") from None
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a split file with keys {SPLITS} ({e})") from e


def _generated_n(root: Path) -> int | None:
    """How many models the procedural generator was asked for in ``root`` (None: unknown)."""
    try:
        return int(json.loads((root / "generate_report.json").read_text())["n"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _id_list(ids: Sequence[str] | str | os.PathLike) -> list[str]:
    """A list of ids, or a file of them (a JSON list, or one id a line)."""
    if isinstance(ids, (str, os.PathLike)):
        text = Path(ids).read_text(encoding="utf-8")
        try:
            loaded = json.loads(text)
        except json.JSONDecodeError:
            loaded = text.split()
        return [str(i) for i in loaded]
    return [str(i) for i in ids]


def unpadded_shard(sampler: Sampler, split: str) -> Sampler:
    """``sampler`` as it is outside a distributed run; inside one (a process group of more
    than one process), this process's share of it, every ``world``-th item from its rank on,
    nothing repeated.

    Lightning's own ``DistributedSampler`` pads every share to the same length by repeating
    items, so a validation or test split whose size the processes do not divide counts some
    models twice and its ACC is not a single process's. The unpadded shares may differ by one
    item (one batch): fine for evaluation, whose metrics sync once at the epoch's end.
    Lightning leaves a ``DistributedSampler`` it is given as it is. A split smaller than the
    processes keeps Lightning's padded sampler (each process needs a batch), with a warning."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return sampler
    world, rank = torch.distributed.get_world_size(), torch.distributed.get_rank()
    if world <= 1:
        return sampler
    if len(sampler) < world:
        log.warning("%s: %d models for %d processes: Lightning's sampler repeats some, so its "
                    "figures count them twice", split, len(sampler), world)
        return sampler
    from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSamplerWrapper
    return UnrepeatedDistributedSamplerWrapper(sampler, num_replicas=world, rank=rank,
                                               shuffle=False)


def _plain(value):
    """Mappings and sequences (omegaconf's included) as plain dicts and lists, recursively;
    anything else as it is."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return [_plain(v) for v in value]
    return value


POINT_DEFAULTS = {"source": "json", "n": 2048, "seed": 0, "noise": 0.0, "rotate": 0.0,
                  "scale": 0.0, "jitter": 0.0, "anisotropic": 0.0, "noise_up_to": 0.0,
                  "subsample": None, "frame": BBOX, "cache": None, "json_root": None,
                  "workers": None, "timeout": 60.0, "progress": True, "mix": None}
POINT_DEFAULTS.update(ScanCorruption.defaults())     # the scan-like corruptions, off


def point_options(points: Mapping | None) -> dict | None:
    """The point-cloud options with their defaults filled in (None: no point clouds)."""
    if points is None or points is False:
        return None
    opts = with_defaults(POINT_DEFAULTS, points, "point-cloud options")
    if opts["source"] not in ("json", "vec"):
        raise ValueError(f"points.source={opts['source']!r}: expected json or vec")
    opts["frame"] = check_frame(opts["frame"] or BBOX, "points.frame")
    ScanCorruption.from_options(opts)           # a probability or magnitude out of range
    # procedural clouds mixed into the training split (None: off)
    opts["mix"] = mix_options(opts["mix"], CLOUD_MIX_DEFAULTS, "points.mix")
    return opts


class CADDataModule(L.LightningDataModule):
    """CAD vectors of a data folder, split as its ``train_val_test_split.json`` says.

    Args:
        root: data folder (``cad_vec/`` and/or ``vectors.h5``, and the split file).
        store: the store to read instead (a packed ``.h5`` or a folder with ``cad_vec/``);
            default ``root/vectors.h5`` if present, else ``root``.
        split_file: default ``root/train_val_test_split.json``.
        batch_size, num_workers: of every DataLoader (workers persist when > 0).
        representation: ``ours`` | ``rel`` | ``trans`` | ``arcmid`` | ``regr``
            (:func:`deepcad_lit.data.variants.get_representation`), applied per item.
        augment: Ours+Aug mixing (``deepcad_lit.data.augment.Augmenter(p=augment_p)``),
            train split only.
        seed: the order, the item seeds of augmentation, the subsamples, the worker seeds.
        max_train, max_val, max_test: keep a random subset of at most this many ids.
        ids: keep only these ids in every split (a list, or a file of them).
        split_override: ``{split: [ids]}`` (or a split file) replacing those splits, e.g.
            the same 64 ids for train and validation.
        convert_from, generate: make the data on first use (module doc).
        pin_memory, drop_last: DataLoader options (``drop_last`` for train only).
        points: point clouds in the batches (module doc); None: none.
        stream: train on a pool of procedural models (module doc); None: the fixed split.
        mix: mix procedural models into the real training split (module doc); None: none.
            (``points.mix`` is the point clouds' own: module doc.)
    """

    def __init__(self, root: str, store: str | None = None, split_file: str | None = None,
                 batch_size: int = 512, num_workers: int = 0, representation: str = "ours",
                 augment: bool = False, augment_p: float = 0.5, seed: int = 0,
                 max_train: int | None = None, max_val: int | None = None,
                 max_test: int | None = None, ids: Sequence[str] | str | None = None,
                 split_override: Mapping[str, Sequence[str]] | str | None = None,
                 convert_from: str | None = None, generate: Mapping | None = None,
                 pin_memory: bool = False, drop_last: bool = False,
                 points: Mapping | None = None, stream: Mapping | bool | None = None,
                 mix: Mapping | None = None):
        super().__init__()
        # Hydra hands these over as DictConfig / ListConfig; stored as they come, the
        # checkpoint would hold omegaconf objects that torch.load(weights_only=True) refuses
        ids, split_override, generate = _plain(ids), _plain(split_override), _plain(generate)
        points, stream, mix = _plain(points), _plain(stream), _plain(mix)
        self.save_hyperparameters(logger=False)
        self.points = point_options(points)
        self.stream = stream_options(stream)
        if self.stream is not None and self.points is not None:
            log.info("data.stream is off with point clouds: the stream's models are vectors "
                     "without solids or clouds; the fixed training split is used")
            self.stream = None
        if self.stream is not None and not generate:
            raise ValueError("data.stream draws models of the procedural generator in place of "
                             f"the training split of {root}, which has none (no data.generate):"
                             " it is for data=procedural; set data.stream.enabled=false")
        if self.stream is not None and self.stream["pool"] is None:
            self.stream["pool"] = default_pool(int(generate.get("n") or 0))
        self.stream_dataset: CADVectorDataset | None = None
        self.mix = mix_options(mix)
        if self.mix is not None and self.points is not None:
            log.info("data.mix is off with point clouds: the pool's models are vectors "
                     "without solids or clouds; the real training split alone is used")
            self.mix = None
        if self.mix is not None and generate:
            raise ValueError("data.mix adds procedural models to a real training split; the "
                             f"training split of {root} is procedural already (data.generate):"
                             " use data.stream there, data.mix on real data (data=shared0001,"
                             " data=deepcad)")
        self.mix_dataset: MixDataset | None = None
        self.mix_excluded = 0
        if self.points_mix is not None and generate:
            raise ValueError("points.mix adds procedural clouds to a real training split; the "
                             f"training split of {root} is procedural already (data.generate)")
        self.points_mix_dataset: MixDataset | None = None
        self.points_mix_excluded = 0          # pool models whose vector is held out
        self.points_mix_no_cloud = 0          # pool models without a cloud (solid failed)
        self.stream_excluded = 0
        self.point_store = None
        self.dropped_points: dict[str, int] = {}
        self.root = Path(root)
        self.store_path = Path(store) if store else None
        self.split_file = Path(split_file) if split_file else self.root / SPLIT_NAME
        self.batch_size, self.num_workers = batch_size, num_workers
        self.representation_name = representation
        self._representation = get_representation(representation)
        self.augment, self.augment_p, self.seed = augment, augment_p, seed
        self.max_items = {"train": max_train, "validation": max_val, "test": max_test}
        self.ids_filter = None if ids is None else _id_list(ids)
        self.split_override = split_override
        self.convert_from, self.generate = convert_from, generate
        self.pin_memory, self.drop_last = pin_memory, drop_last
        self.store: VectorStore | None = None
        self.split_ids: dict[str, list[str]] = {}
        self.dropped: dict[str, int] = {}
        self.datasets: dict[str, CADVectorDataset] = {}

    # --- what the model needs to know ------------------------------------------------
    @property
    def representation(self):
        """The Representation object (``n_args``, ``cmd_args_mask``, ``encode``/``decode``)."""
        return self._representation

    @property
    def n_args(self) -> int:
        return int(self._representation.n_args)

    # --- first use -------------------------------------------------------------------
    def prepare_data(self) -> None:
        if self.convert_from and not (self.root / REPORT_NAME).exists():
            log.info("converting %s into %s (first use)", self.convert_from, self.root)
            convert_tree(self.convert_from, self.root, pack=True, progress=True)
        if self.generate:
            opts = dict(self.generate)
            made = _generated_n(self.root) if self.split_file.exists() else None
            if made != opts.get("n"):
                from .procedural import generate_dataset
                log.info("generating procedural data into %s: %s", self.root, opts)
                with progress_bar("procedural models", None) as update:
                    def advance(done: int, total: int) -> None:
                        update(completed=done, total=total)
                    generate_dataset(self.root, progress=advance, **opts)
                pack_tree(self.root)
            elif not (self.root / PACKED_NAME).exists():
                pack_tree(self.root)
        if self.points is not None:
            self.prepare_points()
        if self.points_mix is not None:
            self.prepare_points_mix()
        if self.stream is not None:
            self.prepare_stream()
        if self.mix is not None:
            self.prepare_mix()

    # --- the stream ------------------------------------------------------------------

    @property
    def stream_path(self) -> Path:
        """The stream's packed pool (:func:`deepcad_lit.data.stream.pool_path`)."""
        opts = self.stream or {}
        folder = opts.get("folder") or pool_folder(self.root, int(opts.get("seed", 0)),
                                                   bool(opts.get("checked", False)))
        return pool_path(folder, int(opts.get("pool", 0)))

    def prepare_stream(self) -> Path:
        """Make the stream's pool if it is not on disk (resumable); its path."""
        opts = self.stream
        if self.stream_path.is_file():
            return self.stream_path
        with progress_bar("stream pool models", None) as update:
            def advance(done: int, total: int) -> None:
                update(completed=done, total=total)
            return ensure_pool(self.stream_path.parent, int(opts["pool"]), int(opts["seed"]),
                               bool(opts["checked"]), opts["workers"], progress=advance)

    def setup_stream(self) -> CADVectorDataset:
        """The stream's dataset (made once): the pool's models less those whose vector is a
        validation or test vector of the split (:attr:`stream_excluded` counts them)."""
        if self.stream_dataset is None:
            self.stream_dataset, self.stream_excluded = self._pool_dataset(self.prepare_stream())
            log.info("stream: %d models of %s (%d left out: the vector of a validation or "
                     "test model), %d an epoch", len(self.stream_dataset),
                     self.stream_dataset.store.path, self.stream_excluded,
                     self.stream_epoch_size)
        return self.stream_dataset

    def _pool_dataset(self, path: Path, clouds=None) -> tuple[CADVectorDataset, int]:
        """The dataset of a pool of procedural models (the stream's, the mix's) less those
        whose vector is a vector of the split's validation or test ids, with their count.
        ``clouds`` (``points.mix``: a PointCloudStore of the pool's clouds): also less those
        without a cloud (:attr:`points_mix_no_cloud` counts them), each cloud perturbed as
        the training split's are."""
        if self.store is None:
            self.setup("fit")
        pool = PackedStore(path)
        splits = self._splits()
        held_out = [self.store.get(i) for name in ("validation", "test")
                    for i in splits[name] if i in self.store]
        excluded = set(excluded_ids(pool, held_out))
        ids = [i for i in pool.ids if i not in excluded]
        if clouds is not None:
            self.points_mix_no_cloud = sum(i not in clouds for i in pool.ids)
            ids = [i for i in ids if i in clouds]
        if not ids:
            raise ValueError(f"{pool.path}: no model left after leaving out the "
                             "validation and test vectors" + (
                                 " and those without a cloud" if clouds is not None else ""))
        augmenter = Augmenter(p=self.augment_p) if self.augment else None
        dataset = CADVectorDataset(
            pool, ids, self._representation, augmenter, seed=self.seed, points=clouds,
            perturbation=self.perturbation("train") if clouds is not None else None)
        return dataset, len(excluded)

    @property
    def stream_epoch_size(self) -> int:
        """Samples an epoch of the stream: ``stream.epoch_size``, else the training split's
        size (so validation, the budget and checkpoints keep today's cadence)."""
        size = (self.stream or {}).get("epoch_size")
        if size:
            return int(size)
        if self.store is None:
            self.setup("fit")
        return len(self.split_ids["train"]) or len(self.setup_stream())

    def stream_dataloader(self) -> DataLoader:
        """The training DataLoader over the stream: :class:`StreamSampler`'s order, the
        batches of :meth:`dataloader` (collate, workers, seeds)."""
        dataset = self.setup_stream()
        sampler = StreamSampler(len(dataset), self.stream_epoch_size, seed=self.seed,
                                item_seeds=dataset.augmenter is not None)
        return self._loader(dataset, sampler, drop_last=self.drop_last)

    # --- the mix (deepcad_lit.data.mix) ---------------------------------------------------
    @property
    def mix_path(self) -> Path:
        """The mix's packed pool: ``mix.folder``, else the stream's folder under
        ``mix.root``."""
        opts = self.mix or {}
        folder = opts.get("folder") or pool_folder(opts.get("root") or self.root,
                                                   int(opts.get("seed", 0)),
                                                   bool(opts.get("checked", False)))
        return pool_path(folder, int(opts.get("pool") or 0))

    def prepare_mix(self) -> Path:
        """Make the mix's pool if it is not on disk (resumable); its path. An existing pool
        is only read."""
        path, opts = self.mix_path, self.mix
        if path.is_file():
            return path
        with progress_bar("mix pool models", None) as update:
            def advance(done: int, total: int) -> None:
                update(completed=done, total=total)
            return ensure_pool(path.parent, int(opts["pool"]), int(opts["seed"]),
                               bool(opts["checked"]), opts["workers"], progress=advance)

    def setup_mix(self) -> MixDataset:
        """The mix's dataset (made once): the real training split, then the pool's models
        less those whose vector is a validation or test vector (:attr:`mix_excluded`)."""
        if self.mix_dataset is None:
            self.setup("fit")
            real = self.datasets["train"]
            if not len(real):
                raise ValueError(f"data.mix: {self.store} has no real training model to mix "
                                 "procedural ones into")
            procedural, self.mix_excluded = self._pool_dataset(self.prepare_mix())
            self.mix_dataset = MixDataset(real, procedural)
            share = self.mix["share"]
            log.info("mix: %d real + %d procedural models an epoch (share %.2f), drawn in order "
                     "from %d models of the pool %s (%d left out: the vector of a validation "
                     "or test model)", len(real), procedural_per_epoch(len(real), share), share,
                     len(procedural), procedural.store.path, self.mix_excluded)
        return self.mix_dataset

    def mix_dataloader(self) -> DataLoader:
        """The training DataLoader of the mix: :class:`MixSampler`'s order, the batches of
        :meth:`dataloader` (collate, workers, seeds)."""
        return self._mix_loader(self.setup_mix(), self.mix["share"])

    def _mix_loader(self, dataset: MixDataset, share: float) -> DataLoader:
        """A mix's training DataLoader (``data.mix``'s, ``points.mix``'s): :class:`MixSampler`'s
        order, item seeds where items draw (augmentation, perturbed clouds)."""
        n_real = dataset.n_real
        sampler = MixSampler(n_real, len(dataset.procedural), procedural_per_epoch(n_real, share),
                             seed=self.seed, item_seeds=dataset.augmenter is not None or
                             dataset.random_points)
        return self._loader(dataset, sampler, drop_last=self.drop_last)

    # --- the training pool (the stream's or the mix's; the latent GAN's pool latents) -------
    @property
    def training_pool_path(self) -> Path | None:
        """The packed pool of procedural models the training loop reads: the stream's
        (``data.stream``, instead of the training split), else the mix's (``data.mix``, beside
        it); None when it reads the training split alone (both off, or point clouds)."""
        if self.stream is not None:
            return self.stream_path
        if self.mix is not None:
            return self.mix_path
        return None

    def training_pool(self, n: int | None = None) -> CADVectorDataset | None:
        """The first ``n`` models (None: all) of :attr:`training_pool_path` that the training
        loop may read -- the pool less those whose vector is a validation or test vector, as
        :meth:`setup_stream` / :meth:`setup_mix` leave them out -- in the pool's order, each
        as stored (no augmentation): what the latent GAN's pool latents encode
        (``task=train_lgan latents=pool``). Fewer than ``n`` when the pool has fewer. The
        pool is made if absent. None without a pool."""
        if self.stream is not None:
            pool = self.setup_stream()
        elif self.mix is not None:
            pool = self.setup_mix().procedural
        else:
            return None
        ids = pool.ids if n is None else pool.ids[: int(n)]
        return CADVectorDataset(pool.store, ids, self._representation, seed=self.seed)

    def training_pool_dataloader(self, n: int | None = None) -> DataLoader:
        """The batches of :meth:`training_pool` ``(n)``, in its order (the collate, workers
        and seeds of every split's loader)."""
        dataset = self.training_pool(n)
        if dataset is None:
            raise ValueError(f"{self.root}: no training pool (data.stream and data.mix are off)")
        return self._loader(dataset, SeededSampler(len(dataset), shuffle=False, seed=self.seed),
                            drop_last=False)

    # --- procedural clouds (points.mix, deepcad_lit.data.mix) -----------------------------
    @property
    def points_mix(self) -> dict | None:
        """``points.mix``'s options (None: off)."""
        return (self.points or {}).get("mix")

    def points_mix_paths(self) -> tuple[Path, Path]:
        """(the pool's vectors, its clouds) of ``points.mix``."""
        opts = self.points_mix
        return mix_pool_path(opts), cloud_pool_cache(opts, int(self.points["n"]))

    def prepare_points_mix(self) -> tuple[Path, Path]:
        """Make what ``points.mix``'s pool lacks (its vectors, their clouds; resumable);
        a complete pool is only read. Returns its paths."""
        opts = self.points
        return ensure_cloud_pool(self.points_mix, int(opts["n"]), seed=int(opts["seed"]),
                                 workers=opts["workers"], timeout=opts["timeout"],
                                 progress=bool(opts["progress"]))

    def setup_points_mix(self) -> MixDataset:
        """``points.mix``'s dataset (made once): the real training clouds, then the pool's
        models with a cloud, less those whose vector is a validation or test vector."""
        if self.points_mix_dataset is None:
            from .pointclouds import PointCloudStore
            self.setup("fit")
            real = self.datasets["train"]
            if not len(real):
                raise ValueError(f"points.mix: {self.store} has no real training cloud to mix "
                                 "procedural ones into")
            vectors, cache = self.points_mix_paths()
            if not vectors.is_file() or not cache.is_file():
                self.prepare_points_mix()
            clouds = PointCloudStore(cache)
            procedural, self.points_mix_excluded = self._pool_dataset(vectors, clouds)
            self.points_mix_dataset = MixDataset(real, procedural)
            share = self.points_mix["share"]
            log.info("points.mix: %d real + %d procedural clouds an epoch (share %.2f), drawn "
                     "in order from %d models of the pool %s (clouds %s; %d without a cloud: "
                     "their solid failed or timed out; %d left out: the vector of a "
                     "validation or test model)", len(real),
                     procedural_per_epoch(len(real), share), share, len(procedural), vectors,
                     cache, self.points_mix_no_cloud, self.points_mix_excluded)
        return self.points_mix_dataset

    def points_mix_dataloader(self) -> DataLoader:
        """The training DataLoader of ``points.mix``."""
        return self._mix_loader(self.setup_points_mix(), self.points_mix["share"])

    def _loader(self, dataset, sampler, drop_last: bool) -> DataLoader:
        """The DataLoader of every split, the stream and the mix: the batches' collate,
        workers and seeds."""
        return DataLoader(
            dataset, batch_size=self.batch_size, sampler=sampler,
            collate_fn=CollateVectors(self.n_args, bool(self._representation.quantized)),
            num_workers=self.num_workers, persistent_workers=self.num_workers > 0,
            worker_init_fn=seed_worker,
            generator=torch.Generator().manual_seed(self.seed),
            pin_memory=self.pin_memory, drop_last=drop_last)

    # --- point clouds ----------------------------------------------------------------
    @property
    def points_path(self) -> Path:
        """The point-cloud cache file."""
        from .pointclouds import cache_path
        opts = self.points or POINT_DEFAULTS
        if opts.get("cache"):
            return Path(opts["cache"])
        return cache_path(self.root, opts["source"], opts["n"])

    def _json_root(self) -> Path:
        opts = self.points or {}
        for candidate in (opts.get("json_root"), self.convert_from,
                          self.root / "cad_json"):
            if candidate and Path(candidate).is_dir():
                return Path(candidate)
        raise FileNotFoundError(
            f"points.source=json needs the JSON models of {self.root}: no folder at "
            "points.json_root, data.convert_from or root/cad_json (or use points.source=vec)")

    def point_items(self, ids: Sequence[str]) -> dict[str, object]:
        """{id: what a worker builds}: the JSON file (source json) or the stored vector."""
        from .results import find_gt_json
        store = self.store or self._open_store()
        if self.points["source"] == "vec":
            return {mid: store.get(mid) for mid in ids}
        root = self._json_root()
        return {mid: str(find_gt_json(root, mid) or root / f"{mid}.json") for mid in ids}

    def prepare_points(self):
        """Sample (what is missing of) the clouds of every selected id into the cache."""
        from .pointclouds import build_point_cache
        opts = self.points
        store = self.store or self._open_store()
        selected = self._select(store)
        ids = list(dict.fromkeys(i for name in SPLITS for i in selected[name]))
        return build_point_cache(
            self.points_path, self.point_items(ids), n_points=int(opts["n"]),
            source=opts["source"], seed=int(opts["seed"]), workers=opts["workers"],
            timeout=opts["timeout"], progress=bool(opts["progress"]))

    def perturbation(self, split: str):
        """What the clouds of ``split`` go through: every option on the training split (the
        scan-like corruptions included); ``noise`` (the input setting), ``subsample`` and
        ``frame`` only on the others (one fixed draw per model there). None without point
        clouds."""
        if self.points is None:
            return None
        from .pointclouds import CloudPerturbation
        opts = self.points
        train = split == "train"
        subsample = opts.get("subsample")
        corruption = ScanCorruption.from_options(opts)
        return CloudPerturbation(
            noise=float(opts["noise"]), subsample=int(subsample) if subsample else None,
            frame=opts["frame"], corruption=corruption if train and corruption.active else None,
            **{key: float(opts[key]) if train else 0.0
               for key in ("rotate", "scale", "jitter", "anisotropic", "noise_up_to")})

    # --- splits ----------------------------------------------------------------------
    def _open_store(self) -> VectorStore:
        path = self.store_path
        if path is None:
            packed = self.root / PACKED_NAME
            path = packed if packed.is_file() else self.root
        return open_store(path)

    def _splits(self) -> dict[str, list[str]]:
        override = self.split_override
        if isinstance(override, (str, os.PathLike)):
            override = read_split(override)
        override = dict(override or {})
        unknown = set(override) - set(SPLITS)
        if unknown:
            raise ValueError(f"split_override has unknown splits {sorted(unknown)}; "
                             f"expected some of {SPLITS}")
        if len(override) == len(SPLITS):
            base = {}
        else:
            base = read_split(self.split_file)
        return {name: _id_list(override[name]) if name in override else base[name]
                for name in SPLITS}

    def _select(self, store: VectorStore) -> dict[str, list[str]]:
        """The ids of each split: in the split (or override), kept by ``ids``, present in
        ``store``, subsampled to ``max_*``. Fills :attr:`dropped`."""
        splits = self._splits()
        keep = None if self.ids_filter is None else set(self.ids_filter)
        selected = {}
        for name in SPLITS:
            ids = splits[name] if keep is None else [i for i in splits[name] if i in keep]
            present = [i for i in ids if i in store]
            self.dropped[name] = len(ids) - len(present)
            if self.dropped[name]:
                log.info("%s: %d of the split file's %d ids are not in %s (a store of part "
                         "of the data, such as one folder: expected); using the %d it holds",
                         name, self.dropped[name], len(ids), store.path, len(present))
            limit = self.max_items[name]
            if limit is not None and len(present) > limit:
                rng = np.random.default_rng([self.seed, SPLITS.index(name)])
                chosen = np.sort(rng.choice(len(present), size=limit, replace=False))
                present = [present[i] for i in chosen]
            selected[name] = present
        return selected

    def setup(self, stage: str | None = None) -> None:
        if self.store is None:
            self.store = self._open_store()
            self.split_ids = self._select(self.store)
            if self.points is not None:
                from .pointclouds import PointCloudStore
                self.point_store = PointCloudStore(self.points_path)
                for name in SPLITS:
                    ids = self.split_ids[name]
                    kept = [i for i in ids if i in self.point_store]
                    self.dropped_points[name] = len(ids) - len(kept)
                    if len(kept) < len(ids):
                        log.info("%s: %d of %d ids have no point cloud in %s; dropped", name,
                                 len(ids) - len(kept), len(ids), self.point_store.path)
                    self.split_ids[name] = kept
            log.info("%s: train %d, validation %d, test %d", self.store,
                     *(len(self.split_ids[n]) for n in SPLITS))
        for name in _STAGE_SPLITS.get(stage, SPLITS):
            if name not in self.datasets:
                augmenter = Augmenter(p=self.augment_p) if (
                    self.augment and name == "train") else None
                self.datasets[name] = CADVectorDataset(
                    self.store, self.split_ids[name], self._representation, augmenter,
                    seed=self.seed, points=self.point_store,
                    perturbation=self.perturbation(name))

    # --- loaders ---------------------------------------------------------------------
    def dataloader(self, split: str, shuffle: bool | None = None,
                   shard: bool = False) -> DataLoader:
        """The DataLoader of ``split`` (train: shuffled, augmented if ``augment``); with
        ``shard``, in a distributed run, this process's share of it, unpadded
        (:func:`unpadded_shard`)."""
        if split not in self.datasets:
            self.setup(None)
        dataset = self.datasets[split]
        train = split == "train"
        shuffle = train if shuffle is None else shuffle
        # item seeds (new draws each epoch) for augmentation, and for perturbed training clouds;
        # the other splits' clouds keep one draw per id
        sampler = SeededSampler(len(dataset), shuffle=shuffle, seed=self.seed,
                                item_seeds=dataset.augmenter is not None or (
                                    train and dataset.random_points))
        if shard:
            sampler = unpadded_shard(sampler, split)
        return self._loader(dataset, sampler, drop_last=self.drop_last and train)

    def train_dataloader(self) -> DataLoader:
        if self.stream is not None:
            return self.stream_dataloader()
        if self.mix is not None:
            return self.mix_dataloader()
        if self.points_mix is not None:
            return self.points_mix_dataloader()
        return self.dataloader("train")

    def val_dataloader(self) -> DataLoader:
        return self.dataloader("validation", shard=True)

    def test_dataloader(self) -> DataLoader:
        return self.dataloader("test", shard=True)

    def predict_dataloader(self) -> DataLoader:
        return self.dataloader("test")


__all__ = ["CADDataModule", "read_split", "SPLITS", "SPLIT_NAME"]
