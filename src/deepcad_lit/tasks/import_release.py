"""``task=import_release``: the DeepCAD release's pretrained files as this project's checkpoints.

    python -m deepcad_lit task=import_release ae=ckpt_epoch1000.pth \\
        [lgan=ckpt_epoch200000.pth] out=DIR

Writes ``DIR/autoencoder.ckpt`` (the ``release`` architecture, weights as they are) and, with
``lgan``, ``DIR/lgan.ckpt`` (the release's GAN, recording ``DIR/autoencoder.ckpt`` by path and
hash, as task=train_lgan's checkpoints do). Each keeps the release file's clock and optimizer
state, so ``task=export_release`` writes the same file back. Each is written atomically. Every
task also takes the ``.pth`` files themselves (``ckpt=``, ``ae_ckpt=``); import once where a
task should find the autoencoder from the GAN's checkpoint alone.
"""

from __future__ import annotations

import logging

from omegaconf import DictConfig

log = logging.getLogger(__name__)


def run(cfg: DictConfig) -> dict[str, str]:
    from deepcad_lit.lit.checkpoints import import_release

    written = import_release(cfg.ae, cfg.out, cfg.get("lgan"))
    for kind, path in written.items():
        log.info("%s -> %s", kind.replace("_", " "), path)
    print("\n".join(f"{kind}: {path}" for kind, path in written.items()))
    return written
