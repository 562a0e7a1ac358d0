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

A generated vector is built by the release's rules (``protocol=release``, the default, as
``task=generate`` and ``task=evaluate_ae`` do: its rows before the first EOS, sketch rows after
the last extrusion dropped; :func:`deepcad_lit.cad.sequence.generated_rows`); the strict count
(the decoded rows as they are) is given beside it, labelled, in ``metrics.json``
(``generated_invalid_strict``, ``valid_share_strict``) and in the table's last column.

The GAN's noise (with ``ckpt=``): N(0, 1), the paper's, by default (``truncation=null``);
``truncation=TAU`` draws it truncated to [-TAU, TAU] (``task=generate``'s option), and a list
(``truncation=[null,1.0,0.5]``) scores each from the one checkpoint in one run, beside the same
baselines: one row each, named ``<method> (truncation TAU)`` (the untruncated row keeps
``method``), each drawn with the same seed (the coordinates inside a bound keep their values),
``truncation`` and ``noise`` in its metrics, the table's note saying a truncated row is not the
paper's protocol. The first entry is the top-level row of ``metrics.json``.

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
from deepcad_lit.cad.atomic import write_text
from deepcad_lit.cad.errors import UsageError
from deepcad_lit.cad.sequence import generated_rows, strict_reason
from deepcad_lit.cad.workers import CloudResult, sample_clouds, summarize, warm_up

from deepcad_lit.data.results import find_gt_json, prediction_files, read_prediction
from deepcad_lit.runs.evaluation import default_gt_json
from deepcad_lit.runs.tables import percent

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

def sample_generated(generated: Mapping[str, Any], ids: Sequence[str], protocol: str,
                     **kw: Any) -> dict[str, CloudResult]:
    """{id: CloudResult} of the generated vectors ``ids``, each built by ``protocol``
    (:func:`deepcad_lit.cad.sequence.generated_rows`; a vector that protocol reads as no
    model gets its reason without a build)."""
    items: dict[str, Any] = {}
    out: dict[str, CloudResult] = {}
    for i in ids:
        try:
            items[i] = generated_rows(generated[i], protocol, str(i))
        except CADFormatError as e:
            out[i] = CloudResult(None, e.reason)
    out.update(sample_clouds(items, **kw, description="generated"))
    return {i: out[i] for i in ids}


def strict_beside(generated: Mapping[str, Any], clouds: Mapping[str, CloudResult]
                  ) -> dict[str, Any]:
    """The strict count of the generated shapes built by the release protocol (``clouds``):
    a shape is valid by the strict reading where it reads the release's rows and built
    (:func:`deepcad_lit.cad.sequence.strict_reason`; nothing is built again)."""
    reasons: dict[str, str] = {}
    for mid, result in clouds.items():
        try:
            reason = strict_reason(generated[mid], str(mid))
        except CADFormatError as e:
            reason = e.reason
        if reason is None and not result.valid:
            reason = result.reason or "invalid"
        if reason is not None:
            reasons[mid] = reason
    n = len(clouds)
    by_reason: dict[str, int] = {}
    for reason in reasons.values():
        by_reason[reason] = by_reason.get(reason, 0) + 1
    return {"generated_invalid_strict": len(reasons),
            "generated_invalid_ratio_strict": len(reasons) / n if n else None,
            "valid_share_strict": 1 - len(reasons) / n if n else None,
            "generated_invalid_by_reason_strict": dict(sorted(by_reason.items(),
                                                              key=lambda kv: -kv[1]))}


def evaluate_generation(generated: Mapping[str, Any], reference: Mapping[str, Any],
                        n_reference: int = 1000, n_generated: int = 3000, n_points: int = 2000,
                        repeats: int = 3, seed: int = 0, workers: int | None = None,
                        timeout: float | None = 30.0, cache_dir: str | os.PathLike | None = None,
                        progress: bool = False, device: str = "cpu", jsd_resolution: int = 28,
                        chunk: int = 64, protocol: str = "release") -> dict[str, Any]:
    """COV, MMD, JSD of ``generated`` (id -> vector, built by ``protocol``: ``release``,
    the default, or ``strict``) against ``reference`` (id -> item).

    Returns ``{"repeats": [per-repeat raw values], "summary": {...}}``; raw values are
    fractions and unscaled distances, the summary adds the tables' units, the protocol and,
    under the release protocol, the strict count beside (:func:`strict_beside`).
    """
    import torch

    from deepcad_lit.metrics import GenerationMetrics

    kw = dict(n_points=n_points, seed=seed, workers=workers, timeout=timeout,
              cache_dir=cache_dir, progress=progress)
    gen_clouds: dict[str, CloudResult] = {}
    ref_clouds: dict[str, CloudResult] = {}
    t0 = time.perf_counter()
    gen_subsets = choose_subsets(list(generated), n_generated, repeats, seed, 1, gen_clouds,
                                 lambda ids: sample_generated(generated, ids, protocol, **kw))
    ref_subsets = choose_subsets(list(reference), n_reference, repeats, seed, 2, ref_clouds,
                                 lambda ids: sample_clouds({i: reference[i] for i in ids}, **kw,
                                                           description="reference"))
    cloud_seconds = time.perf_counter() - t0

    def stack(clouds: dict[str, CloudResult], ids: list[str]):
        return torch.as_tensor(np.stack([clouds[i].points for i in ids])).to(device)

    per_repeat = []
    t0 = time.perf_counter()
    for r, (gen_ids, ref_ids) in enumerate(zip(gen_subsets, ref_subsets)):
        if not ref_ids:
            raise ValueError(f"repeat {r}: no reference shape with a cloud (of "
                             f"{len(reference)}); check the reference data")
        if not gen_ids:            # nothing generated built: nothing to compare (nan)
            log.warning("repeat %d: none of the generated shapes built a solid", r)
            per_repeat.append({"cov": float("nan"), "mmd": float("nan"), "jsd": float("nan"),
                               "n_generated": 0, "n_reference": len(ref_ids)})
            continue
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
        "protocol": protocol,
        "reference_available": len(reference), "reference_sampled": ref_summary["models"],
        "reference_invalid": ref_summary["invalid"],
        "reference_invalid_by_reason": ref_summary["failures"],
        "seconds_clouds": cloud_seconds, "seconds_metrics": metric_seconds,
    }
    if protocol == "release":
        summary.update(strict_beside(generated, gen_clouds))
    return {"repeats": per_repeat, "summary": summary}


# the paper's Table 3 rows (COV %, MMD x 10^2, JSD x 10^2; format.md section 6)
PAPER_ROWS = {"DeepCAD (paper)": (78.13, 1.45, 3.76), "l-GAN (paper)": (77.73, 1.27, 5.02)}
FULL_HEADER = ("| method | COV % | MMD x10^2 | JSD x10^2 | novelty % | unique % | valid % | "
               "valid % (strict) |")
FULL_RULE = "|---|---|---|---|---|---|---|---|"
# what the table's valid columns mean, by the protocol the generated shapes were built by
VALID_NOTES = {
    "release": "valid = share of the shapes built that gave a solid, by the release's rules "
               "(sketch rows after the last extrusion dropped, as task=evaluate_ae builds a "
               "prediction); valid (strict) = the same shapes read as decoded, a sketch after "
               "the last extrusion invalid.",
    "strict": "valid = share of the shapes built that gave a solid, read strictly "
              "(protocol=strict: the decoded rows as they are); no count beside it.",
}


def table_line(method: str, summary: Mapping[str, Any]) -> str:
    """The row of Table 3: method, COV %, MMD x 10^2, JSD x 10^2."""
    return (f"| {method} | {summary['cov_pct']:.2f} | {summary['mmd_x1e2']:.2f} | "
            f"{summary['jsd_x1e2']:.2f} |")


def full_line(method: str, s: Mapping[str, Any]) -> str:
    """A row with novelty, uniqueness and the valid share (by the summary's protocol, then
    the strict one beside it) after Table 3's figures."""
    return (f"| {method} | {s['cov_pct']:.2f} | {s['mmd_x1e2']:.2f} | {s['jsd_x1e2']:.2f} | "
            f"{percent(s.get('novelty'), 1)} | {percent(s.get('uniqueness'), 1)} | "
            f"{percent(s.get('valid_share'), 1)} | {percent(s.get('valid_share_strict'), 1)} |")


def novelty_uniqueness(generated: Mapping[str, np.ndarray],
                       train: Sequence[np.ndarray] | None) -> dict[str, float | None]:
    """Novelty (against ``train``) and uniqueness of every generated vector."""
    from deepcad_lit.metrics import Novelty, Uniqueness
    vecs = [np.asarray(v) for v in generated.values()]
    out: dict[str, float | None] = {"novelty": None, "uniqueness": None}
    if not vecs:
        return out
    unique = Uniqueness()
    unique.update(vecs)
    out["uniqueness"] = float(unique.compute())
    if train:
        novel = Novelty(list(train))
        novel.update(vecs)
        out["novelty"] = float(novel.compute())
    return out


def train_vectors(ref_root: str | os.PathLike, split_file: str | os.PathLike | None = None
                  ) -> dict[str, np.ndarray]:
    """id -> vector of the train split of the data folder ``ref_root`` (what novelty compares
    against, and baseline (b) samples)."""
    items = reference_items(ref_root, "train", None, "vec", split_file)
    return {mid: np.asarray(v) for mid, v in items.items() if not isinstance(v, Path)}


def decode_uniform(ae, n: int, seed: int, batch: int = 256) -> dict[str, np.ndarray]:
    """Baseline (a): ``n`` latents drawn uniformly from the box [-1, 1]^d_z (the range of the
    autoencoder's tanh), decoded: what the decoder makes without a GAN."""
    import torch
    g = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, 77]).generate_state(1)[0]))
    d_z = ae.net.config["d_z"]
    out = {}
    for start in range(0, n, batch):
        m = min(batch, n - start)
        z = torch.rand(m, d_z, generator=g) * 2 - 1
        for k, vec in enumerate(ae.decode_vectors(z).numpy()):
            out[f"uniform_{start + k:06d}"] = vec
    return out


def decode_gan(gan, ae, n: int, seed: int, batch: int = 256,
               truncation: float | None = None) -> dict[str, np.ndarray]:
    """``n`` vectors from the GAN: the same draws ``task=generate`` makes with this seed (and
    this ``truncation`` of the noise; None: N(0, 1))."""
    from deepcad_lit.runs.generation import decode_batch, model_id
    out = {}
    for b in range((n + batch - 1) // batch):
        for k, vec in enumerate(decode_batch(gan, ae, b, batch, seed, truncation)):
            i = b * batch + k
            if i < n:
                out[model_id(i)] = vec
    return out


def truncations(value: Any) -> list[float | None]:
    """The truncations of the GAN's noise to score: ``[None]`` for null (the paper's N(0, 1)),
    ``[tau]`` for a number, a list's values in order (each checked, a repeat once)."""
    from omegaconf import ListConfig

    from deepcad_lit.runs.generation import check_truncation
    values = list(value) if isinstance(value, (list, tuple, ListConfig)) else [value]
    if not values:
        raise UsageError("truncation=[] names no noise to draw from",
                         "truncation=null (the paper's N(0, 1)), a bound such as "
                         "truncation=1.0, or a list such as truncation=[null,1.0,0.5]")
    return list(dict.fromkeys(check_truncation(v) for v in values))


def gan_method(method: str, truncation: float | None) -> str:
    """The table's name of the GAN's row drawn with ``truncation``."""
    return method if truncation is None else f"{method} (truncation {truncation:g})"


def noise_note(taus: Sequence[float | None], method: str) -> str:
    """The table note's sentence on the GAN rows' noise."""
    parts = []
    if None in taus:
        parts.append(f"{method}: the GAN's noise N(0, 1), the paper's.")
    truncated = [t for t in taus if t is not None]
    if truncated:
        parts.append(f"Rows named '(truncation TAU)': the GAN's noise N(0, 1) truncated to "
                     "[-TAU, TAU] (each coordinate drawn again while its magnitude is over "
                     "TAU; the same seed, so coordinates inside keep their values), NOT the "
                     "paper's protocol.")
    return " ".join(parts)


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("generated") and not cfg.get("ckpt"):
        raise ValueError("task=evaluate_gen needs generated=DIR (h5 files with out_vec or vec) "
                         "or ckpt=LGAN.ckpt (a latent GAN checkpoint: it generates them)")
    if cfg.get("workers") != 0:
        warm_up()                  # the workers' kernel imports while torch imports here
    out_dir = Path(cfg.paths.output_dir)
    seed = int(cfg.seed)
    from deepcad_lit.runs.generation import check_protocol, noise_label
    protocol = check_protocol(str(cfg.get("protocol") or "release"))
    taus = truncations(cfg.get("truncation"))
    if not cfg.get("ckpt") and taus != [None]:
        raise UsageError(f"truncation={cfg.truncation} draws the GAN's noise, but "
                         f"generated={cfg.generated} holds shapes drawn already",
                         "ckpt=LGAN.ckpt to draw them truncated here, or truncation=null "
                         "with generated=DIR")
    n_pool = int(cfg.get("n_pool") or int(cfg.n_generated) * int(cfg.repeats))
    sets: dict[str, dict[str, Any]] = {}
    noise: dict[str, float | None] = {}            # the GAN rows' truncation, by method
    ae = None
    unreadable: list[tuple[str, str]] = []
    if cfg.get("ckpt"):
        from deepcad_lit.runs.generation import load_generator, write_generated
        gan, ae = load_generator(cfg.ckpt, cfg.get("ae_ckpt"), cfg.get("device", "cpu"),
                                 task="evaluate_gen")
        for tau in taus:
            generated = decode_gan(gan, ae, n_pool, seed, truncation=tau)
            folder = out_dir / ("generated" if tau is None else f"generated_truncation_{tau:g}")
            for mid, vec in generated.items():
                write_generated(folder / f"{mid}.h5", mid, vec)
            log.info("%d vectors drawn from %s (%s) -> %s", len(generated), cfg.ckpt,
                     noise_label(tau), folder)
            sets[gan_method(cfg.method, tau)] = generated
            noise[gan_method(cfg.method, tau)] = tau
    else:
        generated, unreadable = load_generated(cfg.generated)
        for path, reason in unreadable:
            log.warning("%s: %s (left out)", path, reason)
        sets[cfg.method] = generated

    data = cfg.get("data") or {}
    ref_root = cfg.get("reference") or data.get("root")
    if not ref_root:
        raise ValueError("task=evaluate_gen needs reference=DATA_ROOT (a split file + vectors)")
    json_root = cfg.get("reference_json") or (default_gt_json(cfg) if not cfg.get("reference")
                                              else None)
    if json_root is None and cfg.get("reference") and Path(ref_root, "cad_json").is_dir():
        json_root = str(Path(ref_root, "cad_json"))
    # the split: reference_split_file, else the data config's own split file (data=shared0001
    # reads the release's), else <reference>/train_val_test_split.json
    split_file = cfg.get("reference_split_file") or (
        data.get("split_file") if not cfg.get("reference") else None)
    reference = reference_items(ref_root, cfg.get("reference_split", "test"), json_root,
                                cfg.get("reference_points", "json"), split_file)
    n_json = sum(isinstance(v, Path) for v in reference.values())
    log.info("%d generated shapes (%d unreadable); reference: %d %s shapes of %s "
             "(%d from JSON, %d from vectors)", len(generated), len(unreadable),
             len(reference), cfg.get("reference_split", "test"), ref_root, n_json,
             len(reference) - n_json)

    train = train_vectors(ref_root, split_file) if cfg.get("novelty", True) else {}
    if cfg.get("baselines"):
        if ae is None and cfg.get("ae_ckpt"):
            from deepcad_lit.lit.frozen import load_frozen_autoencoder
            ae = load_frozen_autoencoder(cfg.ae_ckpt, task="evaluate_gen")
        if ae is not None:
            sets["(a) uniform z, decoded"] = decode_uniform(ae, n_pool, seed)
        else:
            log.warning("baseline (a) needs the autoencoder: ckpt=LGAN.ckpt or ae_ckpt=AE.ckpt")
        if train:
            rng = np.random.default_rng([seed, 78])
            ids = list(train)
            pick = rng.choice(len(ids), size=min(n_pool, len(ids)), replace=False)
            sets["(b) training models"] = {ids[i]: train[ids[i]] for i in sorted(pick)}

    n_reference = min(int(cfg.n_reference), len(reference))
    rows: dict[str, dict[str, Any]] = {}
    for method, vectors in sets.items():
        report = evaluate_generation(
            vectors, reference, n_reference=n_reference,
            n_generated=min(int(cfg.n_generated), len(vectors)), n_points=int(cfg.n_points),
            repeats=int(cfg.repeats), seed=seed, workers=cfg.get("workers"),
            timeout=cfg.get("timeout"), cache_dir=cfg.get("cache_dir"),
            progress=bool(cfg.get("progress", True)), device=cfg.get("device", "cpu"),
            jsd_resolution=int(cfg.get("jsd_resolution", 28)), chunk=int(cfg.get("chunk", 64)),
            protocol=protocol)
        s = report["summary"]
        s.update(novelty_uniqueness(vectors, list(train.values()) if train else None))
        s["valid_share"] = (1 - s["generated_invalid_ratio"]
                            if s["generated_invalid_ratio"] is not None else None)
        s.update({"method": method, "generated_unreadable": len(unreadable),
                  "reference_from_json": n_json, "per_repeat": report["repeats"]})
        if method in noise:                         # a GAN row: the noise it was drawn from
            s.update({"truncation": noise[method], "noise": noise_label(noise[method])})
        rows[method] = s
        log.info("%s: generated invalid %d of %d built (%s) %s", method,
                 s["generated_invalid"], s["generated_sampled"], protocol,
                 s["generated_invalid_by_reason"] or "")
        if "generated_invalid_strict" in s:
            log.info("%s: strict, invalid %d of %d %s", method, s["generated_invalid_strict"],
                     s["generated_sampled"], s["generated_invalid_by_reason_strict"] or "")

    lines = [FULL_HEADER, FULL_RULE] + [full_line(m, s) for m, s in rows.items()]
    lines += [f"| {m} | {c:.2f} | {mm:.2f} | {j:.2f} | - | - | - | - |"
              for m, (c, mm, j) in PAPER_ROWS.items()]
    note = (f"\nreference: {n_reference} {cfg.get('reference_split', 'test')} shapes of "
            f"{ref_root}; {min(int(cfg.n_generated), n_pool)} generated per repeat from a pool "
            f"of {n_pool}, {cfg.repeats} repeats, {cfg.n_points} points, the release's "
            "protocol (format.md section 5). Novelty against the train split, uniqueness "
            f"within the pool, {VALID_NOTES[protocol]} The paper's "
            "rows: 1000 reference / 3000 generated on the full DeepCAD test set."
            + (" " + noise_note(taus, cfg.method) if noise else "") + "\n")
    table = "\n".join(lines) + "\n" + note
    main = rows[next(iter(sets))]                   # the GAN's first row, or the folder's
    result = {**main, "methods": rows}
    if noise:
        result["truncations"] = taus
    write_text(out_dir / "metrics.json", json.dumps(result, indent=2, default=str))
    write_text(out_dir / "table.md", table)
    print(table)
    return result
