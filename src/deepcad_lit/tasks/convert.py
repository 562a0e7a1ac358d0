"""``task=convert``: JSON (DeepCAD or Fusion 360) into a ``cad_vec`` tree, its report and
packed store.

The engine is :func:`deepcad_lit.data.convert.convert_tree`; this is its Hydra glue. Relative
``source``/``out`` are taken from the directory the command runs in. ``source`` is a folder
(every file in it that does not parse or convert is skipped and named, the rest converted;
resumable) or one ``.json`` file (written to ``out/cad_vec/XXXX/ID.h5``; a file that does not
convert is an error that says why).
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from deepcad_lit.cad.errors import CADFormatError, UsageError
from deepcad_lit.data.convert import (CONVERTED, SKIPPED, convert_one, convert_tree, model_id,
                                      pack_tree, vec_path)

log = logging.getLogger(__name__)

NAMED_PER_REASON = 5      # skipped ids named in the log for each reason (all in report.json)


def run(cfg: DictConfig) -> dict:
    source = Path(str(cfg.source))
    if not source.exists():
        raise UsageError(f"source {source} does not exist",
                         "source=DIR (a folder of XXXX/ID.json or ID.json files) or "
                         "source=FILE.json")
    if source.is_file() and source.suffix != ".json":
        raise UsageError(f"source {source} is not a .json file",
                         "source=DIR or source=FILE.json (DeepCAD or Fusion 360 JSON)")
    if source.is_file():
        return convert_file(source, Path(str(cfg.out)), cfg.encoding, bool(cfg.pack))
    report = convert_tree(source, cfg.out, encoding=cfg.encoding, workers=cfg.workers,
                          pack=cfg.pack, progress=cfg.get("progress", True))
    for group, entry in report["skipped_by_reason"].items():
        ids = entry["ids"]
        named = ", ".join(ids[:NAMED_PER_REASON]) + (
            f", ... ({len(ids) - NAMED_PER_REASON} more)" if len(ids) > NAMED_PER_REASON else "")
        log.info("skipped %5d  %s: %s", entry["count"], group, named)
    for mid, reason in report["error_reasons"].items():
        log.warning("failed %s: %s (a bug? retried by a rerun)", mid, reason)
    log.info("%d of %d converted into %s (report.json lists every skipped file and why%s)",
             report["converted"], report["total"], cfg.out, ", vectors.h5" if cfg.pack else "")
    return report


def convert_file(source: Path, out: Path, encoding: str, pack: bool) -> dict:
    """One JSON file into ``out/cad_vec/XXXX/ID.h5`` (and ``out/vectors.h5`` of the whole
    tree if ``pack``); a CADFormatError naming the file where it does not convert."""
    mid = model_id(source, source.parent)
    dest = vec_path(out, mid)
    status, reason = convert_one(source, dest, encoding)
    if status == SKIPPED:
        raise CADFormatError(reason or "not converted", str(source))
    if status != CONVERTED:
        raise RuntimeError(f"{source}: {reason}")      # not the file's fault: a bug
    if pack:
        pack_tree(out, attrs={"encoding": encoding})
    log.info("converted %s into %s (id %s)", source, dest, mid)
    return {"total": 1, "converted": 1, "skipped": 0, "errors": 0, "id": mid, "out": str(dest)}
