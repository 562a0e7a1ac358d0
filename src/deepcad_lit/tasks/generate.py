"""``task=generate``: random CAD models from the latent GAN, as vectors, solids and pictures.

    python -m deepcad_lit task=generate ckpt=LGAN.ckpt n=1000 out=DIR [seed=0] [valid_only=true]
        [truncation=TAU]

noise -> generator -> z -> the autoencoder's decoder (argmax) -> vectors -> solids, built in
the fault-isolated workers. Writes into ``out`` (default ``<run dir>/generated``):

- ``models/NNNNNN.h5``: dataset ``out_vec`` (the release's layout: the decoded rows up to and
  including the first EOS), attribute ``id``; beside each valid one ``NNNNNN.step``,
  ``NNNNNN.stl`` and ``NNNNNN.png``;
- ``status.json``: id -> ``"valid"`` or the kernel's reason, updated after every chunk;
- ``report.json``: counts, the valid share, the failures by class and each failure's reason,
  by ``protocol``, and the strict counts beside (``strict``);
- ``gallery.png``: the first ``gallery_n`` models with captions (id, valid or the reason).

Seeded and resumable: model ``i`` is row ``i % batch`` of the noise of batch ``i // batch``,
drawn from a generator seeded ``[seed, i // batch]``, so a rerun makes the same models and
skips those already built (``status.json``); every file is written atomically.
``valid_only=true`` keeps drawing until ``n`` models are valid (at most ``max_draws`` = ``n`` x
``max_draw_factor`` draws; the report says if the cap was reached); the invalid draws' vectors
move to ``rejected/``, so ``models/`` holds exactly the valid ones. That is resampling, and the
report says so (``sampling``).

The noise (``truncation``): N(0, 1) of the generator's ``d_noise`` (64), the paper's and the
release's, by default (``truncation=null``); ``truncation=TAU`` (a number > 0) draws it from
the normal truncated to [-TAU, TAU] instead, each coordinate drawn again while |n| > TAU
(:func:`deepcad_lit.models.latent_gan.truncated_normal`; on the same seeded stream, so the
coordinates already inside keep their values). Not the paper's protocol: the report
(``truncation``, ``noise``, ``sampling``) and the gallery's title say which noise was drawn, and
a folder goes on only with the truncation it was drawn with.

Protocol (``protocol``): ``release`` (the default) builds a decoded vector by the release's
rules, as ``task=evaluate_ae`` does: its rows before the first EOS, sketch rows after the last
extrusion dropped, a segment that does not start with SOL invalid
(:func:`deepcad_lit.cad.sequence.generated_rows`); ``strict`` builds the rows as they are (a
dangling sketch is invalid). The report gives the strict count beside the release's, without
building twice (:func:`deepcad_lit.cad.sequence.strict_reason`). A rerun must use the
protocol the folder was built with.

The GAN checkpoint names its autoencoder (path + sha256); ``ae_ckpt=PATH`` points elsewhere
when the file moved (its hash must still match).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from deepcad_lit.cad.workers import warm_up
from deepcad_lit.runs.generation import (REPORT_NAME, check_protocol, check_truncation, generate,
                                         load_generator)

log = logging.getLogger(__name__)


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("ckpt"):
        raise ValueError("task=generate needs ckpt=PATH (a latent GAN checkpoint of "
                         "task=train_lgan)")
    if cfg.get("workers") != 0:
        warm_up()
    out = Path(cfg.get("out") or Path(cfg.paths.output_dir) / "generated")
    device = cfg.get("device") or "cpu"
    protocol = check_protocol(str(cfg.get("protocol") or "release"))
    truncation = check_truncation(cfg.get("truncation"))
    gan, ae = load_generator(cfg.ckpt, cfg.get("ae_ckpt") or cfg.get("ae"), device)
    report = generate(gan, ae, out, int(cfg.n), seed=int(cfg.seed or 0), protocol=protocol,
                      truncation=truncation,
                      batch=int(cfg.get("batch", 256)), valid_only=bool(cfg.valid_only),
                      max_draw_factor=float(cfg.get("max_draw_factor", 4.0)),
                      workers=cfg.get("workers"), timeout=cfg.get("timeout"),
                      step=bool(cfg.get("step", True)), stl=bool(cfg.get("stl", True)),
                      png=bool(cfg.get("png", True)), size=int(cfg.get("size", 256)),
                      gallery_n=int(cfg.get("gallery_n", 64)),
                      progress=bool(cfg.get("progress", True)))
    share = report["valid_share"]
    print(f"generated {report['drawn']} models into {out / 'models'}: {report['valid']} valid "
          f"({100 * share:.1f}%, {protocol} protocol)" if share is not None
          else "generated nothing")
    print(f"sampling: {report['sampling']}")
    if share is not None and report.get("strict"):
        t = report["strict"]
        print(f"strict (the decoded rows as they are): {t['valid']} valid "
              f"({100 * t['valid_share']:.1f}%)")
    if report["cap_reached"]:
        print(f"valid_only: the cap of {report['max_draws']} draws was reached with "
              f"{report['valid']} of {report['asked']} valid")
    if report["failures_by_class"]:
        print("failures: " + ", ".join(f"{k} {v}" for k, v in report["failures_by_class"].items()))
    print(f"{report['models_per_s']:.2f} models/s; report: {out / REPORT_NAME}"
          + (f"; gallery: {report['gallery']}" if report.get("gallery") else ""))
    return report
