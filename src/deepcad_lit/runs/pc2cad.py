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
