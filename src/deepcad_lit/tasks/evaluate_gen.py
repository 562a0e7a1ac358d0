"""``task=evaluate_gen``: COV, MMD and JSD of generated shapes against the test set (Table 3).

    python -m deepcad_lit task=evaluate_gen generated=DIR [reference=DATA_ROOT] [method=DeepCAD]

The release's protocol (format.md section 5, the paper's supplement): ``n_reference`` (1000)
test shapes and ``n_generated`` (3000) generated shapes, ``n_points`` (2000) points on each
surface, every cloud scaled by 1 / max |p| with no centring; COV = the share of reference
shapes that are the nearest reference of some generated shape, MMD = the mean over reference
shapes of the Chamfer distance to the nearest generated one, JSD = the Jensen-Shannon
divergence of the two sets' points over a 28^3 grid on [-1, 1]. Repeated ``repeats`` (3)
times with fresh random subsets (seeds ``[seed, r]``), averaged. Tables: COV in %, MMD and
JSD x 10^2.

Each model's cloud is sampled once (with ``seed``) and shared by the repeats. A subset holds
only shapes with a cloud: invalid generated shapes are counted (``generated_invalid_ratio``)
and skipped, as are reference shapes the kernel rejects.

Inputs: ``generated``, a folder of h5 files with dataset ``out_vec`` or ``vec``; the reference
set: the ``reference_split`` ids of the data root ``reference`` (default the data config's
root and JSON source), their clouds from the unquantised JSON (``reference_points=json``,
the default where the files exist) or from the vectors (``vec``).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from deepcad_lit.cad import CADFormatError
from deepcad_lit.cad.workers import CloudResult, sample_clouds, summarize, warm_up

from deepcad_lit.data.results import find_gt_json, prediction_files, read_prediction

from .evaluate_ae import default_gt_json

log = logging.getLogger(__name__)

COV_SCALE, MMD_SCALE, JSD_SCALE = 100.0, 1e2, 1e2        # the tables' units
TABLE_HEADER = "| method | COV | MMD | JSD |"
TABLE_RULE = "|---|---|---|---|"


# --- inputs ------------------------------------------------------------------------------

def load_generated(folder: str | os.PathLike
                   ) -> tuple[dict[str, np.ndarray], list[tuple[str, str]]]:
    """Generated vectors of ``folder`` (dataset ``out_vec`` or ``vec``) by id, and the files
    that could not be read [(file, reason)]."""
    vecs, bad = {}, []
    for path in prediction_files(folder):
        try:
            pred = read_prediction(path, datasets=("out_vec",))
        except CADFormatError as e:
            bad.append((str(path), e.reason))
            continue
        key = pred.id if pred.id not in vecs else str(path)
        vecs[key] = pred.out_vec
    return vecs, bad


def reference_items(root: str | os.PathLike, split: str = "test",
                    json_root: str | os.PathLike | None = None, points: str = "json",
                    split_file: str | os.PathLike | None = None) -> dict[str, Any]:
    """id -> item (a JSON path, or a vector) of the ``split`` ids of the data folder ``root``.

    ``points="json"``: the unquantised JSON where ``json_root`` has the file (else the
    vector); ``"vec"``: the vectors of ``root``'s store. Ids without either are dropped
    (logged).
    """
    from deepcad_lit.data.datamodule import SPLIT_NAME, read_split
    from deepcad_lit.data.store import PACKED_NAME, open_store

    root = Path(root)
    ids = read_split(split_file or root / SPLIT_NAME)[split]
    store = None
    packed = root / PACKED_NAME
    if packed.is_file() or (root / "cad_vec").is_dir():
        store = open_store(packed if packed.is_file() else root)
    items: dict[str, Any] = {}
    missing = 0
    for mid in ids:
        json_file = find_gt_json(json_root, mid) if points == "json" else None
        if json_file is not None:
            items[mid] = json_file
        elif store is not None and mid in store:
            try:
                items[mid] = store.get(mid)
            except CADFormatError:
                missing += 1
        else:
            missing += 1
    if missing:
        log.info("reference: %d of %d %s ids have neither JSON nor a vector; dropped",
                 missing, len(ids), split)
    return items


# --- subsets -----------------------------------------------------------------------------

def choose_subsets(ids: Sequence[str], n: int, repeats: int, seed: int, salt: int,
                   clouds: dict[str, CloudResult], sample) -> list[list[str]]:
    """For each repeat, the first ``n`` ids with a cloud in a random order of ``ids``.

    ``clouds`` (id -> CloudResult) is filled as needed by ``sample(ids) -> {id: result}``, so
    only the shapes a subset may use are built.
    """
    orders = [[ids[i] for i in np.random.default_rng([seed, salt, r]).permutation(len(ids))]
              for r in range(repeats)]
    while True:
        subsets, wanted = [], []
        for order in orders:
            chosen = []
            for mid in order:
                result = clouds.get(mid)
                if result is None or result.valid:
                    chosen.append(mid)
                    if result is None:
                        wanted.append(mid)
                    if len(chosen) == n:
                        break
            subsets.append(chosen)
        if not wanted:
            return subsets
        clouds.update(sample(list(dict.fromkeys(wanted))))


# --- the evaluation ----------------------------------------------------------------------

def evaluate_generation(generated: Mapping[str, Any], reference: Mapping[str, Any],
                        n_reference: int = 1000, n_generated: int = 3000, n_points: int = 2000,
                        repeats: int = 3, seed: int = 0, workers: int | None = None,
                        timeout: float | None = 30.0, cache_dir: str | os.PathLike | None = None,
                        progress: bool = False, device: str = "cpu", jsd_resolution: int = 28,
                        chunk: int = 64) -> dict[str, Any]:
    """COV, MMD, JSD of ``generated`` (id -> vector) against ``reference`` (id -> item).

    Returns ``{"repeats": [per-repeat raw values], "summary": {...}}``; raw values are
    fractions and unscaled distances, the summary adds the tables' units.
    """
    import torch

    from deepcad_lit.metrics import GenerationMetrics

    kw = dict(n_points=n_points, seed=seed, workers=workers, timeout=timeout,
              cache_dir=cache_dir, progress=progress)
    gen_clouds: dict[str, CloudResult] = {}
    ref_clouds: dict[str, CloudResult] = {}
    t0 = time.perf_counter()
    gen_subsets = choose_subsets(list(generated), n_generated, repeats, seed, 1, gen_clouds,
                                 lambda ids: sample_clouds({i: generated[i] for i in ids}, **kw,
                                                           description="generated"))
    ref_subsets = choose_subsets(list(reference), n_reference, repeats, seed, 2, ref_clouds,
                                 lambda ids: sample_clouds({i: reference[i] for i in ids}, **kw,
                                                           description="reference"))
    cloud_seconds = time.perf_counter() - t0

    def stack(clouds: dict[str, CloudResult], ids: list[str]):
        return torch.as_tensor(np.stack([clouds[i].points for i in ids])).to(device)

    per_repeat = []
    t0 = time.perf_counter()
    for r, (gen_ids, ref_ids) in enumerate(zip(gen_subsets, ref_subsets)):
        if not gen_ids or not ref_ids:
            raise ValueError(f"repeat {r}: {len(gen_ids)} generated and {len(ref_ids)} "
                             "reference shapes with a cloud; need at least one of each")
        if len(gen_ids) < n_generated or len(ref_ids) < n_reference:
            log.warning("repeat %d: %d generated (asked %d) and %d reference (asked %d) "
                        "shapes with a cloud", r, len(gen_ids), n_generated, len(ref_ids),
                        n_reference)
        gen, ref = stack(gen_clouds, gen_ids), stack(ref_clouds, ref_ids)
        # each cloud scaled by 1 / max |p| (normalize=True), one pairwise matrix for COV + MMD
        metric = GenerationMetrics(normalize=True, chunk=chunk, resolution=jsd_resolution)
        metric = metric.to(device)
        metric.update(gen, ref)
        values = metric.compute()
        per_repeat.append({**{k: float(v) for k, v in values.items()},
                           "n_generated": len(gen_ids), "n_reference": len(ref_ids)})
    metric_seconds = time.perf_counter() - t0
    gen_summary, ref_summary = summarize(gen_clouds), summarize(ref_clouds)

    def mean(key: str) -> float:
        return float(np.mean([p[key] for p in per_repeat]))

    summary = {
        "cov_pct": mean("cov") * COV_SCALE, "mmd_x1e2": mean("mmd") * MMD_SCALE,
        "jsd_x1e2": mean("jsd") * JSD_SCALE,
        "cov_pct_std": float(np.std([p["cov"] for p in per_repeat])) * COV_SCALE,
        "mmd_x1e2_std": float(np.std([p["mmd"] for p in per_repeat])) * MMD_SCALE,
        "jsd_x1e2_std": float(np.std([p["jsd"] for p in per_repeat])) * JSD_SCALE,
        "repeats": repeats, "n_generated": n_generated, "n_reference": n_reference,
        "n_points": n_points, "seed": seed, "jsd_resolution": jsd_resolution,
        "generated_available": len(generated), "generated_sampled": gen_summary["models"],
        "generated_invalid": gen_summary["invalid"],
        "generated_invalid_ratio": (gen_summary["invalid"] / gen_summary["models"]
                                    if gen_summary["models"] else None),
        "generated_invalid_by_reason": gen_summary["failures"],
        "reference_available": len(reference), "reference_sampled": ref_summary["models"],
        "reference_invalid": ref_summary["invalid"],
        "reference_invalid_by_reason": ref_summary["failures"],
        "seconds_clouds": cloud_seconds, "seconds_metrics": metric_seconds,
    }
    return {"repeats": per_repeat, "summary": summary}


def table_line(method: str, summary: Mapping[str, Any]) -> str:
    """The row of Table 3: method, COV %, MMD x 10^2, JSD x 10^2."""
    return (f"| {method} | {summary['cov_pct']:.2f} | {summary['mmd_x1e2']:.2f} | "
            f"{summary['jsd_x1e2']:.2f} |")


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("generated"):
        raise ValueError("task=evaluate_gen needs generated=DIR (h5 files with out_vec or vec)")
    if cfg.get("workers") != 0:
        warm_up()                  # the workers' kernel imports while torch imports here
    out_dir = Path(cfg.paths.output_dir)
    generated, unreadable = load_generated(cfg.generated)
    for path, reason in unreadable:
        log.warning("%s: %s (left out)", path, reason)
    data = cfg.get("data") or {}
    ref_root = cfg.get("reference") or data.get("root")
    if not ref_root:
        raise ValueError("task=evaluate_gen needs reference=DATA_ROOT (a split file + vectors)")
    json_root = cfg.get("reference_json") or (default_gt_json(cfg) if not cfg.get("reference")
                                              else None)
    if json_root is None and cfg.get("reference") and Path(ref_root, "cad_json").is_dir():
        json_root = str(Path(ref_root, "cad_json"))
    reference = reference_items(ref_root, cfg.get("reference_split", "test"), json_root,
                                cfg.get("reference_points", "json"),
                                cfg.get("reference_split_file"))
    n_json = sum(isinstance(v, Path) for v in reference.values())
    log.info("%d generated shapes from %s (%d unreadable); reference: %d %s shapes of %s "
             "(%d from JSON, %d from vectors)", len(generated), cfg.generated, len(unreadable),
             len(reference), cfg.get("reference_split", "test"), ref_root, n_json,
             len(reference) - n_json)
    report = evaluate_generation(
        generated, reference, n_reference=int(cfg.n_reference),
        n_generated=int(cfg.n_generated), n_points=int(cfg.n_points),
        repeats=int(cfg.repeats), seed=int(cfg.seed), workers=cfg.get("workers"),
        timeout=cfg.get("timeout"), cache_dir=cfg.get("cache_dir"),
        progress=bool(cfg.get("progress", True)), device=cfg.get("device", "cpu"),
        jsd_resolution=int(cfg.get("jsd_resolution", 28)), chunk=int(cfg.get("chunk", 64)))
    s = report["summary"]
    s.update({"method": cfg.method, "generated_unreadable": len(unreadable),
              "reference_from_json": n_json})
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in (("metrics.json", json.dumps({**s, "per_repeat": report["repeats"]},
                                                   indent=2)),
                       ("table.md", "\n".join([TABLE_HEADER, TABLE_RULE,
                                               table_line(cfg.method, s)]) + "\n")):
        tmp = out_dir / f".tmp-{name}"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out_dir / name)
    log.info("generated invalid: %d of %d sampled %s", s["generated_invalid"],
             s["generated_sampled"], s["generated_invalid_by_reason"] or "")
    log.info("clouds %.1fs, metrics %.1fs", s["seconds_clouds"], s["seconds_metrics"])
    print(TABLE_HEADER)
    print(TABLE_RULE)
    print(table_line(cfg.method, s))
    return s
