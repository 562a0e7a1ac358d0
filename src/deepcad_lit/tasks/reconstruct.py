"""``task=reconstruct``: encode and decode the test split with a trained autoencoder.

    python -m deepcad_lit task=reconstruct ckpt=PATH [data=...] [out=DIR]
    python -m deepcad_lit task=reconstruct ckpt=PATH decode.mode=valid [decode.candidates=8]
    python -m deepcad_lit task=reconstruct ckpt=PATH split=validation

``split`` (:data:`SCORED_SPLITS`): the test split (the default, the tables'), or the
validation split (what ``select=cd`` of ``task=train`` scores its checkpoints on).

Writes one h5 file per model in the release's result layout, flat: ``out/XXXX_ID.h5`` for the
id ``XXXX/ID`` ("/" replaced by "_"), each with (:mod:`deepcad_lit.data.results`)

- ``out_vec``: the decoder's rows as it made them, (60, 17) int64: the raw argmax of every
  row, unused parameters -1, rows after its own first EOS included -- what the release's
  ``test.py`` keeps (it cuts them at the ground truth's length when it scores), so either
  scoring protocol (``release``, ``strict``) can be applied to the file;
- ``gt_vec``: the input, (N, 17) int64, unpadded, ending in its EOS row;
- attributes ``id``, ``out_rows`` (``raw``), ``decode`` and, for ``decode.mode=valid``,
  ``candidates``, ``candidate`` (the one kept, 0 = the argmax; -1: none built, the argmax
  kept) and ``protocol``.

Decoding (``decode.mode``): ``argmax`` (the paper's; the default, and what every table that
compares with the paper uses) or ``valid``: the argmax and ``decode.candidates - 1`` next most
probable vectors (:func:`deepcad_lit.lit.decoding.decode_candidates`) are built in turn, in
the fault-isolated workers, and the first whose solid and point cloud can be made is kept
(the argmax first, so where it builds nothing changes). "Can be made" is judged by the
scoring ``protocol`` (default ``release``: the rows cut at the ground truth's length, by the
release's segment rules -- a decode that reads the ground truth's length, as that protocol's
scoring does; ``strict``: the prediction up to its own EOS). Its figures are reported apart
from the paper's comparison, labelled ``valid decode``.

Every file is written atomically; a rerun skips models whose file exists and was written the
same way (``overwrite=true`` redoes them all; files of another decode, or of an older
``task=reconstruct`` that cut the prediction at its own EOS, are redone).
"""

from __future__ import annotations

import logging
import os

from omegaconf import DictConfig

from deepcad_lit.cad.errors import UsageError
from deepcad_lit.runs.reconstruction import Decode, check_split, load_model, reconstruct


log = logging.getLogger(__name__)


# --- the job ---------------------------------------------------------------------------

def run(cfg: DictConfig, out: str | os.PathLike | None = None) -> dict:
    """Reconstruct into ``out`` (default ``cfg.out``, else ``<run dir>/predictions``)."""
    from hydra.utils import instantiate

    from deepcad_lit.runs.data_check import check_data

    if not cfg.get("ckpt"):
        raise UsageError(f"task={cfg.get('task_name') or 'reconstruct'} needs a checkpoint",
                         "ckpt=PATH (a trained autoencoder: <run dir>/checkpoints/*.ckpt)")
    out = out or cfg.get("out") or os.path.join(cfg.paths.output_dir, "predictions")
    device = cfg.get("device") or "cpu"
    split = check_split(str(cfg.get("split") or "test"))
    decode = decode_options(cfg)
    if decode.mode == "valid" and cfg.get("workers") != 0:
        from deepcad_lit.cad.workers import warm_up
        warm_up()                  # the workers' kernel imports while the model loads
    check_data(cfg.data)
    model = load_model(cfg.ckpt, device)
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    report = reconstruct(model, datamodule, out, device=device,
                         overwrite=bool(cfg.get("overwrite", False)),
                         progress=bool(cfg.get("progress", True)), decode=decode,
                         split=split)
    log.info("reconstructed %d %s models into %s (%d already there) in %.1fs, %s decode",
             report["written"], split, out, report["skipped"], report["seconds"], decode.mode)
    if decode.mode == "valid":
        log.info("valid decode (%d candidates, %s protocol): %d kept the argmax, %d another "
                 "candidate, %d none that builds (the argmax kept)", decode.candidates,
                 decode.protocol, report["kept_argmax"], report["kept_other"],
                 report["kept_none"])
    return report


def decode_options(cfg: DictConfig) -> Decode:
    """:class:`Decode` of a task's config: ``decode.mode``, ``decode.candidates``,
    ``protocol`` and the evaluation's ``n_points``, ``seed``, ``workers``, ``timeout``,
    ``cache_dir``."""
    d = cfg.get("decode") or {}
    if isinstance(d, str):                    # decode=valid
        d = {"mode": d}
    return Decode(mode=str(d.get("mode", "argmax")), candidates=int(d.get("candidates", 8)),
                  protocol=str(cfg.get("protocol") or "release"),
                  n_points=int(cfg.get("n_points", 2000)), seed=int(cfg.get("seed") or 0),
                  workers=cfg.get("workers"), timeout=cfg.get("timeout", 30.0),
                  cache_dir=cfg.get("cache_dir"))
