"""``task=convert``: a DeepCAD JSON tree into a ``cad_vec`` tree, its report and packed store.

The engine is :func:`deepcad_lit.data.convert.convert_tree`; this is its Hydra glue. Relative
``source``/``out`` are taken from the directory the command runs in.
"""

from __future__ import annotations

import logging

from omegaconf import DictConfig

from deepcad_lit.data.convert import convert_tree

log = logging.getLogger(__name__)


def run(cfg: DictConfig) -> dict:
    report = convert_tree(cfg.source, cfg.out, encoding=cfg.encoding, workers=cfg.workers,
                          pack=cfg.pack, progress=cfg.get("progress", True))
    for group, entry in report["skipped_by_reason"].items():
        log.info("skipped %5d  %s", entry["count"], group)
    log.info("%d of %d converted into %s (report.json%s)", report["converted"],
             report["total"], cfg.out, ", vectors.h5" if cfg.pack else "")
    return report
