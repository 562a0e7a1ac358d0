"""``task=evaluate_pc2cad``: point cloud to CAD on the test split, the supplement's Table 6.

    python -m deepcad_lit task=evaluate_pc2cad ckpt=PATH [data=...] [noise=[0.0,0.02]]

For each input setting (``noise``: 0 is the clean row ``Ours``, 0.02 the noisy
``Ours-noise``, uniform in [-0.02, 0.02] along the normal, one fixed draw per model) and each
decode (``decode``, default both: ``argmax``, the paper's, in the rows above; ``rules``, ours,
the most probable vector that the release's command rules accept, in rows labelled
``rules decode``: :func:`deepcad_lit.lit.decoding.decode_rules`; ``fit``, ours, candidates
built and checked against each model's input cloud alone, the nearest kept, rows labelled
``fit decode``: :mod:`deepcad_lit.lit.fit`, its options the ``fit`` group, its retrieval index
beside the checkpoint, made from the training split where missing; each recorded in the
result file's ``decode``, and a fit's ``fit_cd`` / ``fit_source`` / ``fit_candidates`` /
``fit_built`` beside it): the
encoder maps every test model's cloud (the data's point-cloud cache, ``points``, put in the
frame its checkpoint records unless ``points.frame`` says otherwise) to z, the
autoencoder decodes it, and the predictions (``predictions_<row>/``, the release's result
layout) are scored by :func:`deepcad_lit.tasks.evaluate_ae.evaluate_predictions` exactly as
the autoencoder is: ACC_cmd, ACC_param (eta 3), median CD x 10^3 against the unquantised
JSON shape, invalid ratio. With ``ae_reference`` the autoencoder's own reconstruction of the
same ids is scored beside them (what the point-cloud encoder loses is the gap). Every row is
scored by the release's protocol (``protocol``, default ``release``) and by the strict reading
beside it (``protocols_beside``, default ``[strict]``), each line labelled.

Outputs in the run dir: one folder per row (``per_model.csv``, ``metrics.json``,
``table.md``), and ``table.md`` / ``metrics.json`` of all rows with the paper's two lines
(trained on the full data) under them; the table on stdout.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from deepcad_lit.cad.atomic import write_text
from deepcad_lit.cad.errors import UsageError
from deepcad_lit.data.results import load_predictions

from deepcad_lit.runs.evaluation import (config_protocols, default_gt_json, evaluate_predictions,
                                         write_report)
from deepcad_lit.runs.pc2cad import (build_datamodule, build_index_datamodule, input_frames,
                                     placed_scores)
from deepcad_lit.runs.reconstruction import write_predictions
from deepcad_lit.runs.records import write_json
from deepcad_lit.runs.tables import TABLE_HEADER, TABLE_RULE, table_line

log = logging.getLogger(__name__)

# The supplement's Table 6 (trained on the full DeepCAD data), fractions as our summaries.
PAPER_ROWS = [
    {"method": "Ours (paper, Table 6)", "acc_cmd": 0.8595, "acc_param": 0.7422,
     "cd_median_x1e3": 10.30, "invalid_ratio": 0.1208},
    {"method": "Ours-noise (paper, Table 6)", "acc_cmd": 0.8465, "acc_param": 0.7423,
     "cd_median_x1e3": 10.44, "invalid_ratio": 0.1382},
]


def row_name(noise: float) -> str:
    return "Ours" if not noise else "Ours-noise"


def predict(model, datamodule, out: str | os.PathLike, use_ae: bool = False,
            device: str = "cpu", progress: bool = True, decode: str = "argmax",
            fit_options=None, index=None) -> dict[str, Any]:
    """Write one result file per test model: the point-cloud encoder's decoded prediction
    (or, ``use_ae``, the autoencoder's reconstruction from the vector), decoded by
    ``decode`` (:data:`~deepcad_lit.lit.fit.PC2CAD_DECODES`; ``fit`` checks its candidates
    against the model's input cloud alone, :func:`~deepcad_lit.lit.fit.fit_decode`, and
    records the fit in the file), and the stored vector as ground truth. Returns counts."""
    from deepcad_lit.lit.fit import fit_decode

    def decode_batch(batch: dict, keep: list[int], gts) -> tuple:
        if use_ae:
            z = model.ae.encode(batch["command"][keep].to(device),
                                batch["args"][keep].to(device))
        else:
            z = model(batch["points"][keep].to(device))
        if decode == "fit" and not use_ae:
            choices = fit_decode(model, batch["points"][keep].cpu(), fit_options, index, z=z)
            return (np.stack([c.vec for c in choices]),
                    [{"decode": decode, **c.attrs()} for c in choices])
        ae_decode = "rules" if decode == "fit" else decode     # the autoencoder: no cloud
        return (model.decode_vectors(z, ae_decode).cpu().numpy(),
                [{"decode": ae_decode}] * len(keep))

    out = Path(out)
    datamodule.setup("test")
    written, _ = write_predictions(datamodule, out, decode_batch,
                                   "autoencoder" if use_ae else "point clouds", progress=progress)
    return {"written": written, "out": str(out)}


def training_fit(cfg: DictConfig, model, frame: str, device: str = "cpu",
                 decodes: tuple[str, ...] = ("argmax", "rules")) -> dict[str, Any]:
    """How well the encoder fits the clouds it was trained on: its latent MSE to the
    autoencoder's z and ACC_cmd / ACC_param (release protocol, no kernel) of each decode, on
    the training split's clean clouds (the data's standard cache, one fixed draw a model, in
    ``frame``), beside the test rows (an encoder that scores no better here than on the test
    clouds underfits)."""
    import torch

    from deepcad_lit.metrics import CommandAccuracy, ParameterAccuracy

    points = {**dict(OmegaConf.to_container(cfg.points, resolve=True)), "noise": 0.0,
              "frame": frame}
    datamodule = build_datamodule(cfg, points=points, max_val=0, augment=False)
    datamodule.prepare_data()
    datamodule.setup(None)
    accs = {d: (CommandAccuracy(), ParameterAccuracy(int(cfg.get("eta", 3)))) for d in decodes}
    se, n = 0.0, 0
    with torch.no_grad():
        for batch in datamodule.dataloader("train", shuffle=False):
            z_hat = model(batch["points"].to(device))
            z = model.ae.encode(batch["command"].to(device), batch["args"].to(device))
            se += float(((z_hat - z) ** 2).mean(1).sum())
            n += len(z)
            for d, (cmd, param) in accs.items():
                pred = model.decode_vectors(z_hat, d).cpu()
                cmd.update(pred, batch["vec"])
                param.update(pred, batch["vec"])
    return {"models": n, "mse": se / max(1, n),
            **{d: {"acc_cmd": float(c.compute()), "acc_param": float(p.compute())}
               for d, (c, p) in accs.items()}}


def retrieval_index(cfg: DictConfig, model):
    """The fit check's retrieval index: ``index=PATH``, or the one beside the checkpoint;
    made there from the data's training split where it is missing (it belongs to the
    autoencoder and the split, not to the encoder)."""
    from deepcad_lit.data.retrieval import index_path, write_index
    from deepcad_lit.lit.fit import build_index, load_index

    path = Path(cfg.get("index") or index_path(cfg.ckpt))
    sha = model.hparams["ae_sha256"]
    if not path.exists():
        datamodule = build_index_datamodule(cfg)
        log.info("making the retrieval index of the training split -> %s", path)
        write_index(path, build_index(model.ae, datamodule.dataloader("train", shuffle=False),
                                      sha, progress=bool(cfg.get("progress", True))))
    return load_index(path, sha)


def table(rows: list[dict[str, Any]]) -> str:
    """The Markdown table of ``rows`` (each a summary with a ``method``)."""
    return "\n".join([TABLE_HEADER, TABLE_RULE, *(table_line(r["method"], r) for r in rows)])


def run(cfg: DictConfig) -> dict[str, Any]:
    from deepcad_lit.cad.workers import warm_up

    from deepcad_lit.runs.pc2cad import load_model

    if not cfg.get("ckpt"):
        raise ValueError("task=evaluate_pc2cad needs ckpt=PATH (a checkpoint of "
                         "task=train_pc2cad)")
    if cfg.get("workers") != 0:
        warm_up()
    out_dir = Path(cfg.paths.output_dir)
    device = cfg.get("device") or "cpu"
    model = load_model(cfg.ckpt, cfg.get("ae_ckpt"), device, task="evaluate_pc2cad")
    gt_json = default_gt_json(cfg)
    noises = [float(x) for x in (OmegaConf.to_container(cfg.noise)
                                 if OmegaConf.is_list(cfg.noise) else [cfg.noise])]
    decodes = config_decodes(cfg)
    fit_options = index = None
    if "fit" in decodes:
        from deepcad_lit.lit.fit import FitOptions
        fit_options = FitOptions.from_config(cfg.get("fit"), workers=cfg.get("workers"),
                                             protocol=str(cfg.get("protocol") or "release"))
        if "retrieval" in fit_options.sources and fit_options.retrieval:
            index = retrieval_index(cfg, model)
    settings: list[tuple[str, float, bool, str]] = []
    for decode in decodes:
        settings += [(row_name(x), x, False, decode) for x in noises]
        if cfg.get("ae_reference", True) and decode != "fit":   # fit: the rules row's
            settings.append(("Autoencoder (same ids)", 0.0, True, decode))
    protocols = config_protocols(cfg)
    # the clouds in the frame the encoder was trained on (its checkpoint says), unless told
    frame = cfg.points.get("frame") or model.cloud_frame
    if frame != model.cloud_frame:
        log.warning("points.frame=%s: the encoder was trained on clouds in the %s frame",
                    frame, model.cloud_frame)
    rows = []
    ids: list[str] | None = None
    frames: dict[float, dict] = {}             # the inputs' box frames, per noise setting
    for name, noise, use_ae, decode in settings:
        # only the test split is scored: no clouds are sampled for the others
        datamodule = build_datamodule(cfg, points={**dict(OmegaConf.to_container(
            cfg.points, resolve=True)), "noise": noise, "frame": frame},
            max_train=0, max_val=0)
        datamodule.prepare_data()
        datamodule.setup("test")
        if ids is None:
            ids = list(datamodule.split_ids["test"])
            log.info("test split: %d models with a point cloud (%d without, left out)",
                     len(ids), datamodule.dropped_points.get("test", 0))
        slug = _slug(name) + ("" if decode == "argmax" else f"_{decode}")
        folder = out_dir / f"predictions_{slug}"
        predict(model, datamodule, folder, use_ae=use_ae, device=device,
                progress=bool(cfg.get("progress", True)), decode=decode,
                fit_options=fit_options, index=index)
        preds, unreadable = load_predictions(folder)
        report = evaluate_predictions(
            preds, gt_json=gt_json, n_points=int(cfg.n_points), seed=int(cfg.seed),
            workers=cfg.get("workers"), timeout=cfg.get("timeout"),
            cache_dir=cfg.get("cache_dir"), progress=bool(cfg.get("progress", True)),
            eta=int(cfg.get("eta", 3)), unreadable=unreadable, protocols=protocols)
        write_report(out_dir / slug, name, report)
        for protocol in protocols:          # the headline protocol first, each line labelled
            summary = {"method": name, "noise": noise,
                       **report["protocols"][protocol]["summary"], "decode": decode}
            rows.append(summary)
            log.info("%s", table_line(name, summary))
        if cfg.get("placed", True):         # what task=pc2cad writes: placed on the input
            if noise not in frames:
                frames[noise] = input_frames(build_datamodule(cfg, points={**dict(
                    OmegaConf.to_container(cfg.points, resolve=True)), "noise": noise,
                    "frame": "dataset"}, max_train=0, max_val=0))
            placed = placed_scores(
                preds, frames[noise], gt_json, n_points=int(cfg.n_points), seed=int(cfg.seed),
                workers=cfg.get("workers"), timeout=cfg.get("timeout"),
                cache_dir=cfg.get("cache_dir"), protocol=str(cfg.get("protocol") or "release"))
            write_json(out_dir / slug / "placed.json", placed)
            per_model = placed.pop("per_model")
            summary = {"method": name, "noise": noise, "protocol": "placed",
                       "acc_cmd": rows[-len(protocols)]["acc_cmd"],
                       "acc_param": rows[-len(protocols)]["acc_param"], **placed,
                       "decode": decode}
            rows.append(summary)
            log.info("%s (%d models)", table_line(name, summary), len(per_model))
    text = table(rows + PAPER_ROWS)
    fit = None
    if cfg.get("train_fit", True):
        fit = training_fit(cfg, model, frame, device)
        text += ("\n\nThe training split's clouds (clean, " + str(fit["models"]) + " models): "
                 + ", ".join(f"{d} ACC_cmd {100 * fit[d]['acc_cmd']:.2f} ACC_param "
                             f"{100 * fit[d]['acc_param']:.2f}" for d in ("argmax", "rules"))
                 + f"; latent MSE {fit['mse']:.4f}")
        log.info("training clouds: %s", text.rsplit(": ", 1)[-1])
    write_text(out_dir / "table.md", text + "\n")
    result = {"ckpt": str(cfg.ckpt), "frame": frame, "ae_ckpt": model.hparams["ae_ckpt"],
              "ae_sha256": model.hparams["ae_sha256"], "test_ids": len(ids or []),
              "gt_json": gt_json, "rows": rows, "paper": PAPER_ROWS, "train_fit": fit}
    write_json(out_dir / "metrics.json", result)
    print(text)
    return result


def config_decodes(cfg: DictConfig) -> list[str]:
    """``decode``: one name or a list of :data:`~deepcad_lit.lit.fit.PC2CAD_DECODES`, each a
    set of rows (the paper's argmax first where it is asked, then rules, then fit)."""
    from deepcad_lit.lit.fit import PC2CAD_DECODES

    order = ("argmax", "rules", "fit")
    value = cfg.get("decode") or "argmax"
    names = [str(x) for x in (OmegaConf.to_container(value) if OmegaConf.is_list(value)
                              else [value])]
    bad = [n for n in names if n not in PC2CAD_DECODES]
    if bad or not names:
        raise UsageError(f"decode={names}: expected {', '.join(order)} (or a list of them)",
                         "decode=[argmax,rules,fit] (the default) or decode=argmax")
    return sorted(dict.fromkeys(names), key=order.index)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_").lower()


__all__ = ["run", "predict", "table", "PAPER_ROWS", "row_name"]
