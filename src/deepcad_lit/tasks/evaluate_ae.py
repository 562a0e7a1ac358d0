"""``task=evaluate_ae``: the autoencoder's Table 2 line (ACC_cmd, ACC_param, CD, invalid).

    python -m deepcad_lit task=evaluate_ae predictions=DIR [gt_json=DIR] [method=Ours]
    python -m deepcad_lit task=evaluate_ae ckpt=PATH [data=...]   # reconstructs first
    python -m deepcad_lit task=evaluate_ae ckpt=PATH split=validation   # the validation split

Scored as format.md section 5 says, by the release's protocol (``protocol=release``, the
default and the tables'; :mod:`deepcad_lit.data.results`): the prediction's rows cut at the
ground truth's length, rows after its own EOS included, for ACC; its solid built from those
rows by the release's segment rules (sketch rows after the last extrusion ignored, each
profile stopped at its first EOS, a segment that does not start with SOL invalid). The
stricter reading (``strict``: the prediction up to its own EOS, a dangling sketch invalid)
is scored beside it (``protocols_beside=[strict]``), each line labelled:

- ACC_cmd, ACC_param (eta = 3 levels, discrete parameters exactly) per model over the ground
  truth's rows before its first EOS, then the mean over models (a model with nothing to score
  has no ACC_param and is left out of that mean);
- Chamfer distance between 2000 points on the predicted solid and 2000 on the ground truth's,
  in the normalised [-1, 1] space with no centring; median (the headline), mean and 10%
  trimmed mean, printed x 10^3, over the models where both clouds exist;
- beside it, over *all* models (:func:`deepcad_lit.metrics.functional.chamfer_over_all`):
  ``cd_median_all_x1e3``, the median with a model that has no CD (its prediction invalid, or
  -- ``gt_invalid`` counts them -- its ground truth's cloud missing) counted as infinite,
  null when half or more have none; ``close_share``, the share of all models with
  CD <= 20 x 10^-3 (``close``: their count, per model in ``per_model.csv``);
- invalid ratio: the share of predictions with no solid or no cloud.

Ground-truth points come from the unquantised JSON model where its file is found under
``gt_json`` (the release's way: the JSON solid scaled by ``seq.normalization_scale()``), else
from the ``gt_vec`` of the result file; ``gt_points=json|vec`` forces one. ``metrics.json``
says how many came from each. The JSON may be DeepCAD's or Fusion 360 Gallery's (each file
read by the reader its content asks for, :func:`deepcad_lit.cad.fusion360.load_cad_json`):
``data=fusion360`` is the paper's cross-dataset test, and its table gets the paper's Table 4
line beside ours (:data:`PAPER_ROWS`). Outputs in the run dir: ``per_model.csv`` (the
headline protocol's), ``per_model_strict.csv``, ``metrics.json`` (every protocol's summary
under ``protocols``), ``table.md`` (the paper's layout), and the table on stdout.
``decode.mode=valid`` (with ``ckpt``): the validity-aware decode of ``task=reconstruct``,
labelled ``valid decode`` in the table. ``split=validation`` (with ``ckpt``): the validation
split reconstructed and scored in place of the test split (``split`` in ``metrics.json``;
what ``select=cd`` of ``task=train`` ranks its checkpoints by). A result file
that cannot be read is named in the log and counted invalid; the run goes on.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from deepcad_lit.cad.errors import UsageError
from deepcad_lit.cad.workers import default_workers, warm_up
from deepcad_lit.data.results import load_predictions
from deepcad_lit.runs.evaluation import (config_protocols, default_gt_json,
                                         evaluate_predictions, summaries_beside, write_report)
from deepcad_lit.runs.tables import percent, table_lines

log = logging.getLogger(__name__)

# The paper's own lines, printed beside ours where the data is the paper's test set:
# Table 4 (DeepCAD trained on its data, tested on Fusion 360 Gallery files).
PAPER_ROWS = {
    "fusion360": {"method": "DeepCAD (paper, Table 4)", "acc_cmd": 0.9790,
                  "acc_param": 0.9645, "cd_median_x1e3": 0.796, "invalid_ratio": 0.0162},
}


def paper_row(cfg: DictConfig) -> dict[str, Any] | None:
    """The paper's line for this run's data (``PAPER_ROWS`` by the data config's name, or
    ``paper_row=fusion360``), or None."""
    name = cfg.get("paper_row")
    if name is None:
        try:
            from hydra.core.hydra_config import HydraConfig
            name = HydraConfig.get().runtime.choices.get("data")
        except (ImportError, ValueError):
            name = None
    return PAPER_ROWS.get(str(name)) if name else None


def run(cfg: DictConfig) -> dict[str, Any]:
    protocols = config_protocols(cfg)
    gt_json = default_gt_json(cfg) if cfg.get("gt_points", "auto") != "vec" else None
    if cfg.get("workers") != 0:
        warm_up()                  # the workers' kernel imports while torch imports here
    out_dir = Path(cfg.paths.output_dir)
    predictions = cfg.get("predictions")
    split = None                   # result files given: whatever split they are of
    if not predictions:
        if not cfg.get("ckpt"):
            raise UsageError("task=evaluate_ae needs something to score",
                             "predictions=DIR (result files of task=reconstruct) or "
                             "ckpt=PATH (an autoencoder checkpoint: reconstructs first)")
        from deepcad_lit.runs.registry import task_entry
        predictions = cfg.get("out") or str(out_dir / "predictions")
        split = task_entry("reconstruct")(cfg, out=predictions)["split"]
    preds, unreadable = load_predictions(predictions)
    if not preds and not unreadable:
        raise UsageError(f"no result files (*.h5) in {predictions}",
                         "predictions=DIR of task=reconstruct's output, or ckpt=PATH")
    for path, reason in unreadable:
        log.warning("unreadable result file %s: %s (counted invalid)", path, reason)
    old = sum(p.cut_at_own_eos for p in preds)
    if old:
        log.warning("%d result files hold the prediction cut at its own EOS (an older "
                    "task=reconstruct): the release protocol counts their rows after it as "
                    "EOS; rerun task=reconstruct (it writes all the decoder's rows)", old)
    log.info("%d result files in %s; ground truth points from %s", len(preds) + len(unreadable),
             predictions, f"JSON under {gt_json} where found, else gt_vec" if gt_json
             else "gt_vec")
    report = evaluate_predictions(
        preds, gt_json=gt_json, gt_points=cfg.get("gt_points", "auto"),
        n_points=int(cfg.n_points), seed=int(cfg.seed), workers=cfg.get("workers"),
        timeout=cfg.get("timeout"), cache_dir=cfg.get("cache_dir"),
        progress=bool(cfg.get("progress", True)), eta=int(cfg.get("eta", 3)),
        trim=float(cfg.get("trim", 0.1)), unreadable=unreadable, protocols=protocols)
    if split is not None:
        for scored in report["protocols"].values():
            scored["summary"]["split"] = split
    s = report["summary"]
    paper = paper_row(cfg)
    paths = write_report(out_dir, cfg.method, report, paper)
    log.info("kernel + sampling %.1fs, CD %.1fs: %.2f models/s on %s workers (%d of %d clouds "
             "from the cache)", s["seconds_clouds"], s["seconds_cd"], s["models_per_s"] or 0,
             default_workers() if cfg.get("workers") is None else cfg.workers,
             s["clouds_cached"], s["clouds"])
    log.info("ground truth points: %s; %d ground truths invalid %s", s["gt_points"],
             s["gt_invalid"], s["gt_invalid_by_reason"] or "")
    for name in protocols:
        t = report["protocols"][name]["summary"]
        if t["cd_median_x1e3"] is not None:
            log.info("[%s] CD x 10^3 over %d models: median %.3f, mean %.3f, trimmed mean "
                     "(%.0f%%) %.3f", t["protocol_label"], t["cd_models"], t["cd_median_x1e3"],
                     t["cd_mean_x1e3"], 100 * t["cd_trim"], t["cd_trimmed_mean_x1e3"])
        all_median = t["cd_median_all_x1e3"]
        log.info("[%s] over all %d models, an invalid one as infinite: median CD x 10^3 %s; "
                 "%d close (CD <= %g x 10^-3), %s %%", t["protocol_label"], t["models"],
                 "- (half or more invalid)" if all_median is None else f"{all_median:.3f}",
                 t["close"], t["close_cd_x1e3"], percent(t["close_share"]))
        log.info("[%s] invalid %d of %d: %s", t["protocol_label"], t["invalid"], t["models"],
                 t["invalid_by_reason"])
    if unreadable:
        log.info("%d unreadable result files among them: %s", len(unreadable),
                 ", ".join(Path(p).name for p, _ in unreadable))
    for line in table_lines(cfg.method, s, paper, summaries_beside(report)):
        print(line)
    log.info("wrote %s", ", ".join(str(p) for p in paths.values()))
    return s
