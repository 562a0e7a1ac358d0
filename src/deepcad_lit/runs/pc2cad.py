"""The point-cloud encoder's checkpoint (:func:`load_model`) and its data
(:func:`build_datamodule`: the data config with the task's point clouds), which
``task=pc2cad``, ``task=train_pc2cad`` and ``task=evaluate_pc2cad`` share."""

from __future__ import annotations

import os
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf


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
