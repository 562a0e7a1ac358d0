"""``task=interpolate``: the models along the line between two models' latents.

    python -m deepcad_lit task=interpolate ckpt=AE.ckpt a=ID b=ID [k=8] [data=...] [out=DIR]

Encodes models ``a`` and ``b`` (ids of the data's store, any split), decodes ``k`` latents
evenly spaced from z_a to z_b (both ends included: the ends are the two reconstructions), and
builds each in the fault-isolated workers, by the release's rules as ``task=generate`` does
(sketch rows after the last extrusion dropped). Writes into ``out`` (default
``<run dir>/interpolation``): ``step_NN.h5`` (``out_vec``), ``step_NN.step`` / ``.stl`` /
``.png`` for each valid one, and ``strip.png``: the k pictures in a row, captioned with t.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from deepcad_lit.cad.artifacts import export_model, framed_picture
from deepcad_lit.cad.workers import sample_clouds, warm_up
from deepcad_lit.runs.generation import write_generated

log = logging.getLogger(__name__)


def interpolate_latents(z_a, z_b, k: int):
    """(k, d) latents evenly spaced from z_a to z_b (both included)."""
    import torch
    if k < 2:
        raise ValueError(f"k must be at least 2 (both ends), got {k}")
    t = torch.linspace(0, 1, k, dtype=z_a.dtype, device=z_a.device)[:, None]
    return (1 - t) * z_a[None] + t * z_b[None]


def run(cfg: DictConfig) -> dict[str, Any]:
    import torch
    from hydra.utils import instantiate
    from deepcad_lit.cad.render import gallery, save_png
    from deepcad_lit.data.dataset import CADVectorDataset, CollateVectors
    from deepcad_lit.lit.frozen import load_frozen_autoencoder

    for key in ("ckpt", "a", "b"):
        if not cfg.get(key):
            raise ValueError("task=interpolate needs ckpt=AE.ckpt a=ID b=ID (ids of the data)")
    if cfg.get("workers") != 0:
        warm_up()
    k = int(cfg.get("k", 8))
    out = Path(cfg.get("out") or Path(cfg.paths.output_dir) / "interpolation")
    model = load_frozen_autoencoder(cfg.ckpt, option="ckpt", task="interpolate")
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    datamodule.setup("test")
    ids = [str(cfg.a), str(cfg.b)]
    for mid in ids:
        if mid not in datamodule.store:
            raise ValueError(f"id {mid!r} is not in {datamodule.store.path} (ids look like "
                             f"{next(iter(datamodule.split_ids['test']), 'XXXX/ID')!r})")
    rep = datamodule.representation
    dataset = CADVectorDataset(datamodule.store, ids, rep)
    batch = CollateVectors(rep.n_args, bool(rep.quantized))([dataset[0], dataset[1]])
    if len(batch["id"]) != 2:
        raise ValueError(f"cannot read the vectors of {ids} from {datamodule.store.path}")
    with torch.no_grad():
        z = model.encode(batch["command"], batch["args"])
        vecs = model.decode_vectors(interpolate_latents(z[0], z[1], k)).numpy()
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for i, vec in enumerate(vecs):
        path = out / f"step_{i:02d}.h5"
        write_generated(path, f"{ids[0]}->{ids[1]} t={i / (k - 1):.3f}", vec)
        paths[i] = str(path)
    results = sample_clouds(paths, n_points=256, workers=cfg.get("workers"),
                            timeout=cfg.get("timeout"),
                            job=functools.partial(export_model, size=int(cfg.get("size", 256)),
                                                  protocol="release"),   # as task=generate
                            progress=bool(cfg.get("progress", True)),
                            description="interpolate")
    tiles, frames, captions = [], [], []
    for i, result in results.items():
        tile, frame = framed_picture(paths[i], None if result.valid else result.reason or "invalid")
        tiles.append(tile)
        frames.append(frame)
        captions.append(f"t={i / (k - 1):.2f}" + ("" if result.valid else " invalid"))
    # one scale along the strip (a tile too small for it keeps its own, captioned so)
    strip = save_png(gallery(tiles, captions, cols=k, title=f"{ids[0]} -> {ids[1]}",
                             frames=frames), out / "strip.png")
    n_valid = sum(r.valid for r in results.values())
    print(f"{k} models from {ids[0]} to {ids[1]}: {n_valid} valid; strip: {strip}")
    return {"out": str(out), "valid": n_valid, "k": k, "strip": str(strip),
            "failures": {i: r.reason for i, r in results.items() if not r.valid}}
