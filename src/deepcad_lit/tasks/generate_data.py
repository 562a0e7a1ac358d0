"""``task=generate_data``: the built-in procedural data set, and how it compares with the real one.

The engine is :func:`deepcad_lit.data.procedural.generate_dataset`; this is its Hydra glue.
It logs the speed (models/s), the share of first draws that were valid, and the sequence
length and extrusion-count histograms of the data set beside those of the real models in
``${paths.shared_dir}/deepcad/cad_json/0001`` when that folder exists (its own only otherwise).
A relative ``out`` is taken from the directory the command runs in.
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from deepcad_lit.cad.h5io import read_vec
from deepcad_lit.data.procedural import (format_comparison, generate_dataset, reference_statistics,
                                         vector_statistics)

log = logging.getLogger(__name__)


def _progress(every: int):
    def report(done: int, total: int) -> None:
        if done == total or done % every == 0:
            log.info("%d / %d models", done, total)
    return report


def run(cfg: DictConfig) -> dict:
    out = Path(cfg.out)
    n = int(cfg.n)
    report = generate_dataset(out, n, seed=int(cfg.seed), workers=cfg.workers,
                              progress=_progress(max(1, n // 10)))
    results = report.pop("results")
    speed = report["models_per_s"]
    log.info("%d written, %d already there, %d failed in %.1f s: %s models/s, %s of first draws valid",
             report["written"], report["resumed"], report["failed"], report["seconds"],
             "-" if speed is None else f"{speed:.2f}",
             "-" if report["first_draw_valid"] is None else f"{report['first_draw_valid']:.1%}")
    for mid, err in report["failures"].items():
        log.warning("failed %s: %s", mid, err)
    if report["rejections"]:
        log.info("rejected draws by reason: %s", report["rejections"])
    vectors = [read_vec(out / "cad_vec" / f"{r.id}.h5") for r in results if r.error is None]
    generated = vector_statistics(vectors)
    real = None
    reference = Path(cfg.paths.shared_dir) / "deepcad" / "cad_json" / "0001"
    if cfg.get("compare", True) and reference.is_dir():
        real = reference_statistics(reference, max_files=cfg.get("reference_max_files"),
                                    workers=cfg.workers)
    elif cfg.get("compare", True):
        log.info("no real data at %s: the generated statistics alone", reference)
    log.info("the data set beside the real data of %s:\n%s",
             reference if real is not None else "(none)", format_comparison(generated, real))
    log.info("split %s in %s", report["split"], out / "train_val_test_split.json")
    report["statistics"] = {"generated": generated, "real": real}
    return report
