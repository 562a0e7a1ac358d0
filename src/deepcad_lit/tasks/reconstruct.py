"""``task=reconstruct``: encode and decode the test split with a trained autoencoder.

    python -m deepcad_lit task=reconstruct ckpt=PATH [data=...] [out=DIR]

Writes one h5 file per model in the release's result layout, flat: ``out/XXXX_ID.h5`` for the
id ``XXXX/ID`` ("/" replaced by "_"), each with

- ``out_vec``: the decoded prediction, (N, 17) int64, unpadded: up to and including its first
  EOS row (the whole prediction, so its solid is the one the model made);
- ``gt_vec``: the input, (N, 17) int64, unpadded, ending in its EOS row;
- attribute ``id``: the model's id as the split spells it.

The release wrote its vectors cut before the ground truth's EOS; :func:`read_prediction`
reads both (its files are named ``ID_vec.h5``). Every file is written atomically; a rerun
skips models whose file exists (``overwrite=true`` redoes them).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from omegaconf import DictConfig

from deepcad_lit.cad.errors import UsageError
from deepcad_lit.data.results import prediction_filename, write_prediction


log = logging.getLogger(__name__)


# --- the job ---------------------------------------------------------------------------

def reconstruct(model, datamodule, out: str | os.PathLike, device: str = "cpu",
                overwrite: bool = False, progress: bool = True) -> dict:
    """Encode and decode every model of the test split; write their result files.

    ``model``: a CADAutoencoder (``reconstruct(command, args)`` -> release vectors
    (B, 60, 17), argmax decoding mapped back from its representation); ``datamodule``: a
    CADDataModule of the same representation (its test loader and its ``store``, whose
    vectors are written as ``gt_vec``). Returns counts and timing.
    """
    import torch

    out = Path(out)
    datamodule.setup("test")
    if datamodule.representation.name != model.representation.name:
        raise UsageError(f"the checkpoint's representation {model.representation.name!r} is "
                         f"not the data's {datamodule.representation.name!r}",
                         f"data.representation={model.representation.name} (the "
                         "checkpoint's), or a checkpoint trained on this representation")
    model = model.to(device).eval()
    done = {p.name for p in out.glob("*.h5")} if out.is_dir() and not overwrite else set()
    written = skipped = 0
    t0 = time.perf_counter()
    loader = datamodule.test_dataloader()
    bar = None
    if progress:
        from rich.progress import Progress
        bar = Progress()
        bar.start()
        task = bar.add_task("reconstruct", total=len(loader))
    try:
        with torch.no_grad():
            for batch in loader:
                keep = [k for k, mid in enumerate(batch["id"])
                        if prediction_filename(mid) not in done]
                skipped += len(batch["id"]) - len(keep)
                if keep:
                    preds = model.reconstruct(batch["command"][keep].to(device),
                                              batch["args"][keep].to(device)).cpu().numpy()
                    for k, pred in zip(keep, preds):
                        mid = batch["id"][k]
                        # the ground truth as stored: the release vector, not a round trip
                        # through the representation
                        write_prediction(out, mid, pred, datamodule.store.get(mid))
                        written += 1
                if bar is not None:
                    bar.update(task, advance=1)
    finally:
        if bar is not None:
            bar.stop()
    seconds = time.perf_counter() - t0
    return {"written": written, "skipped": skipped, "seconds": seconds, "out": str(out)}


def load_model(ckpt: str | os.PathLike, device: str = "cpu"):
    """The autoencoder LightningModule of a checkpoint (its network rebuilt from its config),
    loaded as torch loads by default (``weights_only``). A UsageError names a file that is
    missing or is not an autoencoder checkpoint."""
    from deepcad_lit.lit.autoencoder import CADAutoencoder
    from .train import read_checkpoint

    path = Path(ckpt)
    if not path.is_file():
        raise UsageError(f"checkpoint {path} does not exist",
                         "ckpt=PATH of a checkpoint that task=train wrote "
                         "(<run dir>/checkpoints/*.ckpt)")
    hp = read_checkpoint(path).get("hyper_parameters") or {}
    if "net_config" not in hp:
        raise UsageError(f"{path} is not an autoencoder checkpoint (its hyperparameters have "
                         "no net_config)",
                         "ckpt=PATH of a checkpoint that task=train wrote")
    return CADAutoencoder.load_from_checkpoint(str(path), map_location=device)


def run(cfg: DictConfig, out: str | os.PathLike | None = None) -> dict:
    """Reconstruct into ``out`` (default ``cfg.out``, else ``<run dir>/predictions``)."""
    from hydra.utils import instantiate

    from .train import check_data

    if not cfg.get("ckpt"):
        raise UsageError(f"task={cfg.get('task_name') or 'reconstruct'} needs a checkpoint",
                         "ckpt=PATH (a trained autoencoder: <run dir>/checkpoints/*.ckpt)")
    out = out or cfg.get("out") or os.path.join(cfg.paths.output_dir, "predictions")
    device = cfg.get("device") or "cpu"
    check_data(cfg.data)
    model = load_model(cfg.ckpt, device)
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    report = reconstruct(model, datamodule, out, device=device,
                         overwrite=bool(cfg.get("overwrite", False)),
                         progress=bool(cfg.get("progress", True)))
    log.info("reconstructed %d test models into %s (%d already there) in %.1fs",
             report["written"], out, report["skipped"], report["seconds"])
    return report
