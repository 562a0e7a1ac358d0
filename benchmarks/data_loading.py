"""Data loading rate: batches/s at batch 512 from the packed store and from the cad_vec tree.

    .venv/bin/python benchmarks/data_loading.py [--root DIR] [--batch 512] [--workers 0 2]
                                                [--seconds 5] [--representation ours]
                                                [--augment]

Data: ``--root`` (a folder with ``cad_vec/``, and ``vectors.h5`` for the packed store), by
default the real models of ../shared/data cad_json/0001 converted into
``.cache/shared0001`` on first use (what ``conf/data/shared0001.yaml`` uses). Every store id
is loaded (not only a split), through the project's Dataset, collate and seeded sampler, the
DataLoader of ``CADDataModule``. Prints one line per store and worker count: batches/s and
vectors/s, to be put beside ``benchmarks/train_step.py``'s training step rate.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from deepcad_lit.data.augment import Augmenter
from deepcad_lit.data.convert import REPORT_NAME, convert_tree
from deepcad_lit.data.dataset import CADVectorDataset, CollateVectors, SeededSampler, seed_worker
from deepcad_lit.data.store import PACKED_NAME, open_store
from deepcad_lit.data.variants import get_representation

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))


def default_root() -> Path:
    root = ROOT / ".cache" / "shared0001"
    if not (root / REPORT_NAME).exists():
        source = SHARED / "deepcad" / "cad_json" / "0001"
        if not source.is_dir():
            raise SystemExit(f"no data: {source} is absent; pass --root")
        print(f"converting {source} into {root} (first use)")
        convert_tree(source, root, progress=False)
    return root


def rate(store_path: Path, batch: int, workers: int, seconds: float, representation: str,
         augment: bool) -> tuple[float, float, int]:
    """(batches/s, vectors/s, vectors) over whole epochs for about ``seconds``."""
    store = open_store(store_path)
    rep = get_representation(representation)
    dataset = CADVectorDataset(store, store.ids, rep, Augmenter() if augment else None)
    loader = DataLoader(dataset, batch_size=batch,
                        sampler=SeededSampler(len(dataset), True, 0, item_seeds=augment),
                        collate_fn=CollateVectors(rep.n_args, rep.quantized),
                        num_workers=workers, persistent_workers=workers > 0,
                        worker_init_fn=seed_worker, generator=torch.Generator().manual_seed(0))
    for _ in loader:        # warm-up epoch: worker start, page cache
        break
    n_vec, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for b in loader:
            n_vec += len(b["id"])
    dt = time.perf_counter() - t0
    return n_vec / batch / dt, n_vec / dt, len(dataset)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=None)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--representation", default="ours")
    ap.add_argument("--augment", action="store_true")
    a = ap.parse_args()
    root = a.root or default_root()
    stores = [("packed", root / PACKED_NAME), ("cad_vec", root)]
    print(f"data loading, batch {a.batch}, representation {a.representation}"
          f"{', augment' if a.augment else ''}, {root} (torch threads {torch.get_num_threads()})")
    for name, path in stores:
        if not path.exists():
            print(f"{name:8s} absent ({path})")
            continue
        for workers in a.workers:
            bps, vps, n = rate(path, a.batch, workers, a.seconds, a.representation, a.augment)
            print(f"{name:8s} workers={workers}: {bps:8.2f} batches/s  ({vps:9.0f} vectors/s, "
                  f"{n} vectors an epoch)")


if __name__ == "__main__":
    main()
