"""The point-cloud encoder's checkpoint (:func:`load_model`), its data
(:func:`build_datamodule`: the data config with the task's point clouds) and the fit check's
retrieval index of its training split (:func:`write_retrieval_index`), which
``task=pc2cad``, ``task=train_pc2cad`` and ``task=evaluate_pc2cad`` share."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


def load_model(ckpt: str | os.PathLike, ae_ckpt: str | None = None, device: str = "cpu",
               task: str = "pc2cad"):
    """The PointCloudEncoderModule of a checkpoint of task=train_pc2cad, in eval mode
    (``ae_ckpt``: where its autoencoder is now, if it moved); loaded with
    ``weights_only=True``. Any other file: a CheckpointError saying what it is."""
    from deepcad_lit.lit.checkpoint_kinds import expect
    from deepcad_lit.lit.pc2cad import PointCloudEncoderModule

    found = expect(ckpt, ("pc2cad",), "ckpt", task)
    kwargs = {"ae_ckpt": str(ae_ckpt)} if ae_ckpt else {}
    model = PointCloudEncoderModule.load_from_checkpoint(str(found.path), map_location=device,
                                                         weights_only=True, **kwargs)
    return model.eval()


def point_options(cfg: DictConfig) -> dict:
    """The task's ``points`` options as a plain dict."""
    points = cfg.get("points")
    return dict(OmegaConf.to_container(points, resolve=True)) if points is not None else {}


def build_datamodule(cfg: DictConfig, **overrides):
    """The data config's CADDataModule with point clouds (``cfg.points``), the task's
    ``batch_size``, and ``overrides``."""
    kwargs: dict[str, Any] = {"points": point_options(cfg)}
    if cfg.get("batch_size"):
        kwargs["batch_size"] = int(cfg.batch_size)
    kwargs.update(overrides)
    return hydra.utils.instantiate(cfg.data, **kwargs)


def build_index_datamodule(cfg: DictConfig):
    """The data config's CADDataModule as the retrieval index reads it: the vectors of its
    splits as stored (no point clouds, no augmentation, no stream or mix)."""
    return hydra.utils.instantiate(cfg.data, augment=False, stream=None, mix=None,
                                   batch_size=256)


def write_retrieval_index(cfg: DictConfig, model, checkpoint_dir: Path) -> Path:
    """The fit check's retrieval index of the training split
    (:class:`~deepcad_lit.data.retrieval.RetrievalIndex`), beside the checkpoints, where
    ``task=pc2cad`` finds it."""
    from deepcad_lit.data.retrieval import INDEX_NAME, write_index
    from deepcad_lit.lit.fit import build_index

    datamodule = build_index_datamodule(cfg)
    datamodule.prepare_data()
    datamodule.setup(None)
    index = build_index(model.ae, datamodule.dataloader("train", shuffle=False),
                        model.hparams["ae_sha256"], progress=bool(cfg.get("progress", True)))
    path = write_index(Path(checkpoint_dir) / INDEX_NAME, index)
    log.info("retrieval index of %d training models -> %s", len(index), path)
    return path


def input_frames(datamodule) -> dict:
    """{id: the box frame of the model's input cloud} of the test split of ``datamodule`` (a
    DataModule whose clouds are in the dataset frame, drawn as the encoder's were: the same
    draw before the framing, which comes last)."""
    from deepcad_lit.cad.frame import BoxFrame

    datamodule.setup("test")
    frames = {}
    for batch in datamodule.test_dataloader():
        for mid, cloud in zip(batch["id"], batch["points"].numpy()):
            frames[mid] = BoxFrame.fit(cloud[:, :3])
    return frames


def placed_scores(preds, frames: dict, gt_json, n_points: int = 2000, seed: int = 0,
                  workers: int | None = None, timeout: float | None = 30.0,
                  cache_dir=None, protocol: str = "release") -> dict:
    """The figures of what ``task=pc2cad`` writes for each prediction's input: its rows read
    as that task reads them (:func:`~deepcad_lit.cad.sequence.generated_rows`, no cut at the
    ground truth's length), the solid placed on the input cloud's box (``frames``, dataset
    frame), sampled, against the same ground-truth clouds as the release protocol's CD.
    Returns ``cd_median_x1e3`` (valid models), ``cd_median_all_x1e3`` (an invalid one
    infinite), ``close_share``, ``invalid_ratio``, ``models`` and ``per_model``
    ({id: CD x 10^3 or None})."""
    import numpy as np
    import torch

    from deepcad_lit.cad.fit import placed_samples
    from deepcad_lit.cad.workers import default_workers, run_jobs, sample_clouds
    from deepcad_lit.data.results import cut_at_eos, find_gt_json
    from deepcad_lit.metrics import functional as F

    preds = [p for p in preds if p.id in frames]
    gt_items = {p.id: find_gt_json(gt_json, p.id) for p in preds}
    gt_items = {k: v for k, v in gt_items.items() if v is not None}
    gt = sample_clouds(gt_items, n_points=n_points, seed=seed, workers=workers,
                       timeout=timeout, cache_dir=cache_dir)
    payloads = [{"vec": cut_at_eos(p.out_vec), "center": frames[p.id].center,
                 "scale": frames[p.id].scale, "protocol": protocol} for p in preds]
    placed: dict[int, np.ndarray] = {}

    def done(k: int, result) -> None:
        if result.valid:
            placed[k] = result.points

    run_jobs(payloads, placed_samples, n_points, seed,
             default_workers() if workers is None else int(workers), timeout, done)
    distances = torch.full((len(preds),), float("nan"), dtype=torch.float64)
    pairs = [k for k, p in enumerate(preds) if k in placed and p.id in gt and gt[p.id].valid]
    if pairs:
        a = torch.as_tensor(np.stack([placed[k] for k in pairs]))
        b = torch.as_tensor(np.stack([gt[preds[k].id].points for k in pairs]))
        distances[torch.tensor(pairs)] = F.chamfer_distance(a, b).double()
    valid = torch.tensor([k in placed for k in range(len(preds))], dtype=torch.bool)
    finite = distances[~distances.isnan()]
    everything = float(F.median_all(distances)) if len(preds) else float("nan")
    return {"models": len(preds),
            "cd_median_x1e3": float(F.median(finite)) * 1e3 if len(finite) else None,
            "cd_median_all_x1e3": everything * 1e3 if np.isfinite(everything) else None,
            "close_share": float(F.close_share(distances)) if len(preds) else None,
            "invalid_ratio": float(F.invalid_ratio(valid)) if len(preds) else None,
            "per_model": {p.id: (None if distances[k].isnan() else float(distances[k]) * 1e3)
                          for k, p in enumerate(preds)}}
