"""The Dataset of CAD vectors: store -> representation (-> augmentation) -> padded arrays.

An item is a dict ``command`` (60,) int64, ``args`` (60, n_args) int64 (-1 unused) or float32
for a non-quantised representation, ``vec`` (60, 17) int64 (the release vector the
representation was made from: the ground truth every variant is scored against), ``id`` str;
:class:`CollateVectors` stacks items into the batch (``command`` (B, 60) int64, ``args``
(B, 60, n_args), ``vec`` (B, 60, 17), ``id`` list).

Bad items: a vector the store cannot give (missing, corrupt or outside the format: a
:class:`CADFormatError` naming the file) becomes ``None`` with one warning per id, and the
collate function leaves it out, so the batch is one shorter instead of failing. Only a batch
whose every item is bad comes out empty (B = 0).

Point clouds (optional, :mod:`deepcad_lit.data.pointclouds`): with a ``points`` store the
item also has ``points`` (n, 6) float32, points then normals, subsampled, perturbed and
framed by :class:`~deepcad_lit.data.pointclouds.CloudPerturbation` (a subset of a denser
cloud, noise along the normals, jitter, rotation, scale; the encoder's frame) when asked;
the batch stacks them to (B, n, 6).
An id without a cloud becomes None like an unreadable vector (the DataModule leaves such
ids out of its splits beforehand).

Determinism: :class:`SeededSampler` draws the order and one seed per item from
``(seed, epoch)`` in the main process; the item's augmentation uses only its own seed, so a
batch does not depend on which worker made it, nor on ``num_workers``.
"""

from __future__ import annotations

import logging
import random
import zlib
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from deepcad_lit.cad import CADFormatError, macro as M

from .store import VectorStore

log = logging.getLogger(__name__)


def pad_encoded(arr: np.ndarray, quantized: bool, length: int = M.MAX_TOTAL_LEN
                ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 1 + n_args) encoded rows -> command (length,) int64 (EOS-padded) and args
    (length, n_args) int64 or float32 (-1-padded)."""
    arr = np.asarray(arr)
    n = arr.shape[0]
    if n > length:
        raise CADFormatError(f"{n} rows > {length}")
    command = np.full(length, M.EOS_IDX, dtype=np.int64)
    command[:n] = arr[:, 0]
    args = np.full((length, arr.shape[1] - 1), M.PAD_VAL,
                   dtype=np.int64 if quantized else np.float32)
    args[:n] = arr[:, 1:]
    return command, args


class CADVectorDataset(Dataset):
    """The vectors ``ids`` of ``store`` in representation ``representation``.

    ``dataset[i]`` or ``dataset[(i, item_seed)]`` (what :class:`SeededSampler` yields) -> an
    item dict, or None where the vector cannot be read (module doc). With an ``augmenter``
    (``augmenter(vec, sample_other, rng) -> vec``, :class:`deepcad_lit.data.augment.Augmenter`),
    each item may be mixed with other items of this dataset, all drawn by
    ``rng = default_rng(item_seed)`` (``item_seed`` None: ``(seed, i)``, the same every epoch).

    Point clouds: ``points`` (a store with ``get(id) -> (n, 6)``, e.g.
    :class:`deepcad_lit.data.pointclouds.PointCloudStore`) adds ``points`` to each item,
    subsampled, perturbed and framed by ``perturbation``
    (:class:`deepcad_lit.data.pointclouds.CloudPerturbation`), drawn from
    ``default_rng([item_seed, 1])`` when the sampler gives item seeds (a new draw each epoch),
    else from ``(seed, crc32(id))`` (the same draw every time: a fixed noisy test set).
    """

    def __init__(self, store: VectorStore, ids: Sequence[str], representation,
                 augmenter=None, seed: int = 0, length: int = M.MAX_TOTAL_LEN,
                 points=None, perturbation=None):
        self.store = store
        self.ids = list(ids)
        self.representation = representation
        self.augmenter = augmenter
        self.seed = seed
        self.length = length
        self.points = points
        self.perturbation = perturbation
        self._warned: set[str] = set()

    @property
    def random_points(self) -> bool:
        """Whether the clouds are perturbed at all (then the sampler should give item seeds
        to draw anew each epoch)."""
        return self.points is not None and self.perturbation is not None and bool(
            self.perturbation.active)

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, key: int | tuple[int, int]) -> dict | None:
        index, item_seed = key if isinstance(key, tuple) else (key, None)
        mid = self.ids[index]
        try:
            vec = self.store.get(mid)
            if self.augmenter is not None:
                rng = np.random.default_rng(
                    [self.seed, index] if item_seed is None else item_seed)
                vec = self.augmenter(vec, lambda: self._other(index, rng), rng)
            arr = self.representation.encode(vec)
            command, args = pad_encoded(arr, self.representation.quantized, self.length)
        except CADFormatError as e:
            self._warn(mid, e)
            return None
        # the release vector too: every representation is scored against it (for a lossy
        # one, Alt-ArcMid, decode(encode(vec)) is not the ground truth)
        item = {"command": command, "args": args, "vec": M.pad_vector(vec, self.length),
                "id": mid}
        if self.points is not None:
            try:
                cloud = self.points.get(mid)
            except KeyError:
                self._warn(mid, CADFormatError("no point cloud", mid))
                return None
            if self.perturbation is not None and not self.perturbation.identity:
                rng = np.random.default_rng(
                    [self.seed, zlib.crc32(mid.encode()), 1] if item_seed is None
                    else [item_seed, 1])
                cloud = self.perturbation(cloud, rng)
            item["points"] = np.asarray(cloud, dtype=np.float32)
        return item

    def _other(self, index: int, rng: np.random.Generator) -> np.ndarray:
        """Another item's vector, drawn by ``rng`` (no rows if it cannot be read: the
        augmenter then draws again or leaves the item alone)."""
        j = int(rng.integers(len(self.ids) - 1)) if len(self.ids) > 1 else 0
        j += j >= index
        if j >= len(self.ids):
            return np.zeros((0, M.N_COLS), dtype=np.int64)
        try:
            return self.store.get(self.ids[j])
        except CADFormatError as e:
            self._warn(self.ids[j], e)
            return np.zeros((0, M.N_COLS), dtype=np.int64)

    def _warn(self, mid: str, error: CADFormatError) -> None:
        if mid not in self._warned:     # once per id and process
            self._warned.add(mid)
            log.warning("skipping %s: %s", mid, error)


class CollateVectors:
    """Items -> the batch dict; leaves out None items (unreadable vectors)."""

    def __init__(self, n_args: int, quantized: bool = True, length: int = M.MAX_TOTAL_LEN):
        self.n_args, self.quantized, self.length = n_args, quantized, length

    def __call__(self, items: Sequence[dict | None]) -> dict:
        items = [it for it in items if it is not None]
        if not items:
            return {"command": torch.empty((0, self.length), dtype=torch.int64),
                    "args": torch.empty((0, self.length, self.n_args),
                                        dtype=torch.int64 if self.quantized else torch.float32),
                    "vec": torch.empty((0, self.length, M.N_COLS), dtype=torch.int64),
                    "id": []}
        batch = {"command": torch.from_numpy(np.stack([it["command"] for it in items])),
                 "args": torch.from_numpy(np.stack([it["args"] for it in items])),
                 "vec": torch.from_numpy(np.stack([it["vec"] for it in items]).astype(np.int64)),
                 "id": [it["id"] for it in items]}
        if "points" in items[0]:                 # point clouds (B, n, 6)
            batch["points"] = torch.from_numpy(np.stack([it["points"] for it in items]))
        return batch


class SeededSampler(Sampler):
    """Indices 0..n-1 (shuffled if ``shuffle``), as ``(index, item_seed)`` pairs if
    ``item_seeds``, all drawn from ``(seed, epoch)``.

    Lightning calls :meth:`set_epoch` before each epoch; without it the epoch advances by one
    each time the sampler is iterated. The same seed gives the same epochs.
    """

    def __init__(self, n: int, shuffle: bool = True, seed: int = 0, item_seeds: bool = False):
        self.n, self.shuffle, self.seed, self.item_seeds = n, shuffle, seed, item_seeds
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[int | tuple[int, int]]:
        rng = np.random.default_rng([self.seed, self.epoch])
        self.epoch += 1
        order = rng.permutation(self.n) if self.shuffle else np.arange(self.n)
        if not self.item_seeds:
            return iter(order.tolist())
        seeds = rng.integers(0, 2**63 - 1, self.n)
        return iter(zip(order.tolist(), seeds.tolist()))


def seed_worker(worker_id: int) -> None:
    """``worker_init_fn``: seed numpy and ``random`` from the worker's torch seed (itself
    drawn from the DataLoader's seeded generator), for any randomness outside the items."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


__all__ = ["CADVectorDataset", "CollateVectors", "SeededSampler", "seed_worker",
           "pad_encoded"]
