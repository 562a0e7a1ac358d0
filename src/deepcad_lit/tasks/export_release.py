"""``task=export_release``: a checkpoint of this project in the DeepCAD release's format.

    python -m deepcad_lit task=export_release ckpt=AE.ckpt out=ckpt_epoch1000.pth
    python -m deepcad_lit task=export_release ckpt=LGAN.ckpt out=ckpt_epoch200000.pth

An autoencoder checkpoint of the ``release`` architecture (``model=autoencoder_release``, or
imported by ``task=import_release``) becomes the release's ``{clock, model_state_dict,
optimizer_state_dict, scheduler_state_dict}``; a latent GAN of the release's architecture
(``model=latent_gan_release``) its ``{clock, netG_state_dict, netD_state_dict,
optimizerG_state_dict, optimizerD_state_dict}``. The Adam moments go along where the
checkpoint has them (in the release's parameter order), so the release's trainer can resume.
A checkpoint of another architecture is refused, naming the architecture the format needs.
``out``: the file to write; an existing folder (or a path without a suffix): the release's
default names in it (``ckpt_epoch1000.pth``, ``ckpt_epoch200000.pth``).
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

log = logging.getLogger(__name__)

DEFAULT_NAMES = {"autoencoder": "ckpt_epoch1000.pth", "latent_gan": "ckpt_epoch200000.pth"}


def run(cfg: DictConfig) -> dict[str, str]:
    from deepcad_lit.lit.checkpoints import (expect, export_release_autoencoder,
                                             export_release_gan)

    found = expect(cfg.ckpt, ("autoencoder", "latent_gan"), "ckpt", "export_release")
    out = Path(cfg.out)
    if out.is_dir() or not out.suffix:
        out = out / DEFAULT_NAMES[found.kind]
    export = export_release_autoencoder if found.kind == "autoencoder" else export_release_gan
    path = export(found.path, out)
    log.info("%s %s -> %s (the release's format)", found.kind.replace("_", " "),
             found.path, path)
    print(f"{found.kind}: {path}")
    return {"kind": found.kind, "path": str(path)}
