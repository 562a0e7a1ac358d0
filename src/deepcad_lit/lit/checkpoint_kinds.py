"""Every checkpoint a task takes, recognised by what it holds, never by the file's name.

Five kinds (:data:`KINDS`), told apart by their keys:

- ``autoencoder``, ``latent_gan``, ``pc2cad``: Lightning checkpoints of this project
  (``task=train``, ``task=train_lgan``, ``task=train_pc2cad``), by their hyperparameters;
- ``release_autoencoder``, ``release_gan``: the DeepCAD release's ``ckpt_epoch*.pth`` files
  (format.md section 8), by their state dicts' names.

:func:`read_checkpoint` reads a file with ``weights_only=True`` and names its kind;
:func:`expect` is what a task calls for its option (``ckpt``, ``ae_ckpt``, ...): the file
where it is of a kind the option takes, else a :class:`CheckpointError` that says what the
file is and what the option needs ("this is a latent GAN checkpoint; ae_ckpt needs an
autoencoder checkpoint"). A missing file, a file torch cannot read, a file cut short and a
torch file of some other program each get their own message.

This module reads files and builds nothing, so the LightningModules that load a checkpoint
import it (:mod:`.checkpoints`, which converts the release's format both ways, imports them).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..cad.errors import UsageError

KINDS = {
    "autoencoder": "an autoencoder checkpoint (task=train)",
    "latent_gan": "a latent GAN checkpoint (task=train_lgan)",
    "pc2cad": "a PointNet++ point-cloud encoder checkpoint (task=train_pc2cad)",
    "release_autoencoder": "the DeepCAD release's autoencoder (a ckpt_epoch*.pth of its "
                           "trainer: model_state_dict)",
    "release_gan": "the DeepCAD release's latent GAN (a ckpt_epoch*.pth of its l-GAN "
                   "trainer: netG_state_dict, netD_state_dict)",
}
AUTOENCODERS = ("autoencoder", "release_autoencoder")
GANS = ("latent_gan", "release_gan")

# the key whose presence marks the release's autoencoder state dict
_RELEASE_AE_KEY = "encoder.embedding.command_embed.weight"


class CheckpointError(UsageError, ValueError):
    """A checkpoint that is missing, unreadable, or not of the kind an option takes."""


class MissingCheckpointError(CheckpointError, FileNotFoundError):
    """A checkpoint path with no file."""


@dataclass
class Checkpoint:
    """A checkpoint file as torch read it: its ``kind`` (a key of :data:`KINDS`) and
    contents (``state``)."""

    path: Path
    kind: str
    state: dict[str, Any]

    @property
    def description(self) -> str:
        return KINDS[self.kind]


def kind_of(state: Any) -> str | None:
    """The kind of a loaded checkpoint (a key of :data:`KINDS`), None for anything else."""
    if not isinstance(state, dict):
        return None
    if isinstance(state.get("model_state_dict"), dict) and \
            _RELEASE_AE_KEY in state["model_state_dict"]:
        return "release_autoencoder"
    if isinstance(state.get("netG_state_dict"), dict):
        return "release_gan"
    hp = state.get("hyper_parameters")
    if not isinstance(hp, dict) or "state_dict" not in state:
        return None
    if "generator_config" in hp:
        return "latent_gan"
    if "net_config" in hp and "ae_sha256" in hp:          # an encoder of a frozen autoencoder
        return "pc2cad"
    if "net_config" in hp:
        return "autoencoder"
    return None


def read_checkpoint(path: str | os.PathLike, option: str = "ckpt") -> Checkpoint:
    """The checkpoint at ``path`` (``weights_only=True``), of any kind of :data:`KINDS`.

    Raises :class:`CheckpointError` for a missing file, a file torch cannot read (naming
    whether it is cut short or not a torch file at all) and a torch file of another kind.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingCheckpointError(f"{option}={path}: no such file",
                                     f"{option}=PATH of an existing checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 -- truncated, not torch's, foreign pickle
        raise CheckpointError(f"{option}={path} is {_unreadable(path, e)}",
                              _fix(option)) from e
    kind = kind_of(state)
    if kind is None:
        keys = ", ".join(list(state)[:6]) if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{option}={path} is a torch file but not a checkpoint of this project nor of "
            f"the DeepCAD release (it holds: {keys})", _fix(option))
    return Checkpoint(path, kind, state)


def expect(path: str | os.PathLike, kinds: tuple[str, ...], option: str = "ckpt",
           task: str | None = None) -> Checkpoint:
    """:func:`read_checkpoint`, and a :class:`CheckpointError` unless its kind is one of
    ``kinds``: "<option>=PATH is <what it is>; <option> (of task=...) needs <kinds>"."""
    ckpt = read_checkpoint(path, option)
    if ckpt.kind not in kinds:
        of_task = f" of task={task}" if task else ""
        raise CheckpointError(
            f"{option}={ckpt.path} is {ckpt.description}; {option}{of_task} needs "
            f"{_needs(kinds)}", _fix(option, kinds))
    return ckpt


def _needs(kinds: tuple[str, ...]) -> str:
    if set(kinds) == set(AUTOENCODERS):
        return "an autoencoder checkpoint (task=train, or the release's ckpt_epoch1000.pth)"
    if set(kinds) == set(GANS):
        return ("a latent GAN checkpoint (task=train_lgan, or the release's "
                "ckpt_epoch200000.pth)")
    return " or ".join(KINDS[k] for k in kinds)


def _fix(option: str, kinds: tuple[str, ...] = AUTOENCODERS + GANS + ("pc2cad",)) -> str:
    where = {"autoencoder": "<run dir>/checkpoints/*.ckpt of task=train",
             "latent_gan": "<run dir>/checkpoints/lgan.ckpt of task=train_lgan",
             "pc2cad": "<run dir>/checkpoints/final.ckpt of task=train_pc2cad",
             "release_autoencoder": "the release's ckpt_epoch1000.pth",
             "release_gan": "the release's ckpt_epoch200000.pth"}
    return f"{option}=PATH of " + ", or ".join(where[k] for k in kinds)


def _unreadable(path: Path, error: Exception) -> str:
    """What a file torch cannot load is: empty, not a torch file at all, cut short, or a
    pickle of other objects than tensors and plain values."""
    with open(path, "rb") as f:
        head = f.read(8)
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(error))             # torch's bold markers
    first = next((line.strip() for line in text.splitlines() if line.strip()),
                 type(error).__name__).split(". ")[0]
    if not head:
        return "empty (0 bytes)"
    torch_file = head.startswith(b"PK") or head.startswith(b"\x80")   # zip, or a pickle
    if not torch_file:
        return f"not a checkpoint (not a file torch writes; it begins with {head[:8]!r})"
    if "Weights only load failed" in text:
        what = re.search(r"Unsupported global: GLOBAL (\S+)", text)
        return ("a pickle that holds objects other than tensors and plain values"
                f"{f' ({what.group(1)})' if what else ''}, which this project does not load "
                "(torch.load with weights_only=True)")
    if head.startswith(b"PK"):          # torch's zip container, its end missing
        return (f"a torch file cut short ({path.stat().st_size} bytes; killed while it was "
                f"written, or an incomplete copy?): {first}")
    return f"not a checkpoint torch can read ({first})"


__all__ = ["KINDS", "AUTOENCODERS", "GANS", "Checkpoint", "CheckpointError",
           "MissingCheckpointError", "kind_of", "read_checkpoint", "expect"]
