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
from torch.utils.data import DataLoader

from .augment import Augmenter
from .convert import REPORT_NAME, convert_tree, pack_tree
from .dataset import CADVectorDataset, CollateVectors, SeededSampler, seed_worker
from .store import PACKED_NAME, VectorStore, open_store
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


def _plain(value):
    """Mappings and sequences (omegaconf's included) as plain dicts and lists, recursively;
    anything else as it is."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return [_plain(v) for v in value]
    return value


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
    """

    def __init__(self, root: str, store: str | None = None, split_file: str | None = None,
                 batch_size: int = 512, num_workers: int = 0, representation: str = "ours",
                 augment: bool = False, augment_p: float = 0.5, seed: int = 0,
                 max_train: int | None = None, max_val: int | None = None,
                 max_test: int | None = None, ids: Sequence[str] | str | None = None,
                 split_override: Mapping[str, Sequence[str]] | str | None = None,
                 convert_from: str | None = None, generate: Mapping | None = None,
                 pin_memory: bool = False, drop_last: bool = False):
        super().__init__()
        # Hydra hands these over as DictConfig / ListConfig; stored as they come, the
        # checkpoint would hold omegaconf objects that torch.load(weights_only=True) refuses
        ids, split_override, generate = _plain(ids), _plain(split_override), _plain(generate)
        self.save_hyperparameters(logger=False)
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
            convert_tree(self.convert_from, self.root, pack=True, progress=False)
        if self.generate:
            opts = dict(self.generate)
            made = _generated_n(self.root) if self.split_file.exists() else None
            if made != opts.get("n"):
                from .procedural import generate_dataset
                log.info("generating procedural data into %s: %s", self.root, opts)
                generate_dataset(self.root, **opts)
                pack_tree(self.root)
            elif not (self.root / PACKED_NAME).exists():
                pack_tree(self.root)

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

    def setup(self, stage: str | None = None) -> None:
        if self.store is None:
            self.store = self._open_store()
            splits = self._splits()
            keep = None if self.ids_filter is None else set(self.ids_filter)
            for name in SPLITS:
                ids = splits[name] if keep is None else [i for i in splits[name] if i in keep]
                present = [i for i in ids if i in self.store]
                self.dropped[name] = len(ids) - len(present)
                if self.dropped[name]:
                    log.info("%s: %d of %d ids are not in %s; dropped", name,
                             self.dropped[name], len(ids), self.store.path)
                limit = self.max_items[name]
                if limit is not None and len(present) > limit:
                    rng = np.random.default_rng([self.seed, SPLITS.index(name)])
                    chosen = np.sort(rng.choice(len(present), size=limit, replace=False))
                    present = [present[i] for i in chosen]
                self.split_ids[name] = present
            log.info("%s: train %d, validation %d, test %d", self.store,
                     *(len(self.split_ids[n]) for n in SPLITS))
        for name in _STAGE_SPLITS.get(stage, SPLITS):
            if name not in self.datasets:
                augmenter = Augmenter(p=self.augment_p) if (
                    self.augment and name == "train") else None
                self.datasets[name] = CADVectorDataset(
                    self.store, self.split_ids[name], self._representation, augmenter,
                    seed=self.seed)

    # --- loaders ---------------------------------------------------------------------
    def dataloader(self, split: str, shuffle: bool | None = None) -> DataLoader:
        """The DataLoader of ``split`` (train: shuffled, augmented if ``augment``)."""
        if split not in self.datasets:
            self.setup(None)
        dataset = self.datasets[split]
        train = split == "train"
        shuffle = train if shuffle is None else shuffle
        sampler = SeededSampler(len(dataset), shuffle=shuffle, seed=self.seed,
                                item_seeds=dataset.augmenter is not None)
        return DataLoader(
            dataset, batch_size=self.batch_size, sampler=sampler,
            collate_fn=CollateVectors(self.n_args, bool(self._representation.quantized)),
            num_workers=self.num_workers, persistent_workers=self.num_workers > 0,
            worker_init_fn=seed_worker,
            generator=torch.Generator().manual_seed(self.seed),
            pin_memory=self.pin_memory, drop_last=self.drop_last and train)

    def train_dataloader(self) -> DataLoader:
        return self.dataloader("train")

    def val_dataloader(self) -> DataLoader:
        return self.dataloader("validation")

    def test_dataloader(self) -> DataLoader:
        return self.dataloader("test")

    def predict_dataloader(self) -> DataLoader:
        return self.dataloader("test")


__all__ = ["CADDataModule", "read_split", "SPLITS", "SPLIT_NAME"]
