"""The frozen autoencoder that the latent GAN and the point-cloud encoder build on.

Both record the autoencoder checkpoint they were trained against (its path and its SHA-256),
so that sampling or reconstructing later needs only their own checkpoint: the autoencoder is
found again from the recorded path (or one given explicitly) and checked against the hash, so
a checkpoint retrained in place is caught rather than silently decoding with other weights.
An autoencoder is a checkpoint of ``task=train`` or the DeepCAD release's ``ckpt_epoch*.pth``
(:func:`load_autoencoder`).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from .autoencoder import CADAutoencoder, release_autoencoder_module
from .checkpoint_kinds import AUTOENCODERS, expect


class AutoencoderMismatchError(ValueError):
    """The autoencoder checkpoint found is not the one a model was trained against."""


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """The SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class AutoencoderRef:
    """Where an autoencoder checkpoint is and what its bytes hash to."""

    path: str
    sha256: str

    @classmethod
    def of(cls, path: str | os.PathLike) -> "AutoencoderRef":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"autoencoder checkpoint {path} does not exist "
                                    "(ae_ckpt=PATH: a checkpoint of task=train)")
        return cls(str(path.resolve()), file_sha256(path))


def load_autoencoder(path: str | os.PathLike, device: str | torch.device = "cpu",
                     option: str = "ckpt", task: str | None = None) -> CADAutoencoder:
    """The CADAutoencoder of an autoencoder checkpoint of this project or of the release's
    ``ckpt_epoch*.pth`` (recognised by its keys, :mod:`.checkpoint_kinds`), loaded with
    ``weights_only=True``. Any other file: a CheckpointError that says what it is and that
    ``option`` needs an autoencoder."""
    ckpt = expect(path, AUTOENCODERS, option, task)
    if ckpt.kind == "release_autoencoder":
        return release_autoencoder_module(ckpt).to(device)
    return CADAutoencoder.load_from_checkpoint(str(path), map_location=device,
                                               weights_only=True)


def load_frozen_autoencoder(path: str | os.PathLike, sha256: str | None = None,
                            device: str | torch.device = "cpu", option: str = "ae_ckpt",
                            task: str | None = None) -> CADAutoencoder:
    """The autoencoder of a checkpoint (:func:`load_autoencoder`: this project's or the
    release's), in eval mode with gradients off.

    ``sha256``: the hash the caller was trained against; a different file raises
    :class:`AutoencoderMismatchError` naming both.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"autoencoder checkpoint {path} does not exist")
    if sha256 is not None:
        actual = file_sha256(path)
        if actual != sha256:
            raise AutoencoderMismatchError(
                f"{path}: sha256 {actual[:12]}... is not the autoencoder this model was "
                f"trained against ({sha256[:12]}...); pass the original with ae_ckpt=PATH")
    model = load_autoencoder(path, device, option, task)
    model.eval()
    model.requires_grad_(False)
    return model


__all__ = ["AutoencoderRef", "AutoencoderMismatchError", "file_sha256", "load_autoencoder",
           "load_frozen_autoencoder"]
