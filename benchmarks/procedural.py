"""The procedural generator: speed, valid share, and its statistics beside the real data's.

    .venv/bin/python benchmarks/procedural.py [--n 500] [--seed 0] [--workers N] [--out DIR]
                                              [--no-vectors] [--reference-max-files K]
                                              [--checked 200] [--unchecked 1000] [--rates-only]
                                              [--pool N] [--pool-kind both|checked|vectors]

Generates ``--n`` models with :func:`deepcad_lit.data.procedural.generate_dataset` into a
temporary folder (or ``--out``, which then resumes) and prints:

- speed: models/s over the workers (each model drawn, its solid built and checked, its
  JSON and vector written), and seconds of one worker per model;
- validity: the share of first draws that pass (parse, build a valid solid, convert within
  the limits) -- the raw rate before rejection -- and the reasons of the rejected ones; the
  share of models kept; with vectors (default), the share of the written, quantised vectors
  whose decoded solid is valid too;
- the sequence length and extrusion-count histograms, loops per profile and the
  Line/Arc/Circle mix beside those of ``../shared/data/deepcad/cad_json/0001`` (when present),
  plus the operation and extent-type mixes;
- the rates of one process (``--checked`` / ``--unchecked`` models, seeds of their own, apart
  from the dataset's), what a training stream of models would cost
  (:mod:`deepcad_lit.data.stream`):

  (a) checked, as the dataset makes them: :func:`~deepcad_lit.data.procedural.draw_model`
      (draws until one builds a valid solid, its box the solid's), parse, ``to_vector``;
  (b) vectors only: :func:`~deepcad_lit.data.procedural.sample_model` (one draw, the analytic
      box), parse, ``to_vector``, no solid; its time split into the draw and the conversion;

  then for each unchecked draw what the check says (the share that would fail it, and why,
  its time), and for those that pass, how far the analytic box is from the solid's: the
  ratio of their largest corners (the normalisation scale) and how many vectors, rows and
  used parameters differ once quantised, and by how many levels at most;
- with ``--pool N``: the stream's pool of N models made by
  :func:`~deepcad_lit.data.stream.ensure_pool` (``--workers`` processes, default all cores)
  into a temporary folder, checked and/or vectors only: seconds, models/s, its size on disk,
  and the seconds to open it and leave out the vectors of 200 fixed models.

``--rates-only`` skips the dataset part. It ends in one JSON line of the figures, the CPU named.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.errors import CADError
from deepcad_lit.cad.h5io import read_vec
from deepcad_lit.cad.json_io import parse_json
from deepcad_lit.cad.solid import build_solid
from deepcad_lit.data.stream import ensure_pool
from deepcad_lit.data.procedural import (draw_model, finalize_model, format_comparison,
                                         generate_dataset, reference_statistics, sample_model,
                                         vector_statistics)
from deepcad_lit.machine import cpu_name

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))


def _mix(counts: dict) -> str:
    total = max(sum(counts.values()), 1)
    return ", ".join(f"{k.replace('FeatureOperation', '').replace('FeatureExtentType', '')} "
                     f"{v / total:.1%}"
                     for k, v in counts.items())


def _rng(seed: int, index: int, tag: int) -> np.random.Generator:
    # seeds of their own: [seed, index, tag] with tag != 0 is no dataset model's [seed, index]
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), int(tag)]))


def _reason(err: CADError) -> str:
    return err.reason.split(":", 1)[0].split(" (", 1)[0].strip()


def _warm_up(seed: int, n: int = 20) -> None:
    """A few models drawn and checked first, uncounted: the kernel's first calls are slow."""
    for i in range(n):
        draw_model(_rng(seed, i, 3))


def _spread(ms: list[float]) -> dict:
    a = np.array(ms)
    return {"ms_p50": float(np.median(a)), "ms_p90": float(np.quantile(a, 0.9)),
            "ms_max": float(a.max())}


def checked_rate(seed: int, n: int) -> dict:
    """(a): ``n`` models drawn and checked as the dataset makes them, in this process."""
    draws, times = 0, []
    for i in range(n):
        t0 = time.perf_counter()
        d = draw_model(_rng(seed, i, 1))
        parse_json(d.doc).to_vector("release")
        times.append(1000 * (time.perf_counter() - t0))
        draws += d.tries
    dt = sum(times) / 1000
    return {"n": n, "seconds": dt, "models_per_s": n / dt, "ms_per_model": 1000 * dt / n,
            **_spread(times), "draws_per_model": draws / n}


def unchecked_rate(seed: int, n: int) -> dict:
    """(b) and the check of the same draws: rates, failures, the box's effect on the vector."""
    t_draw = t_vec = t_check = 0.0
    times = []
    over_limits = 0
    failed: Counter = Counter()
    ratios, n_vec_diff, n_rows, n_rows_diff, n_par, n_par_diff, max_lv = [], 0, 0, 0, 0, 0, 0
    n_ok = 0
    for i in range(n):
        t0 = time.perf_counter()
        doc = sample_model(_rng(seed, i, 2))
        t1 = time.perf_counter()
        checked_doc = copy.deepcopy(doc)        # the check writes its box into the document
        try:
            seq = parse_json(doc)
            vec = seq.to_vector("release")
        except CADError:
            over_limits += 1
            vec = None
        t2 = time.perf_counter()
        t_draw, t_vec = t_draw + t1 - t0, t_vec + t2 - t1
        times.append(1000 * (t2 - t0))
        t3 = time.perf_counter()
        try:
            true_seq = finalize_model(checked_doc)
        except CADError as e:
            t_check += time.perf_counter() - t3
            failed[_reason(e)] += 1
            continue
        t_check += time.perf_counter() - t3
        if vec is None:
            continue
        n_ok += 1
        ratios.append(float(np.max(np.abs(seq.bbox))) / float(np.max(np.abs(true_seq.bbox))))
        true_vec = true_seq.to_vector("release")
        if true_vec.shape != vec.shape:       # the scale changes no row, so never expected
            n_vec_diff += 1
            continue
        used = M.CMD_ARGS_MASK[vec[:, 0]]
        diff = (true_vec[:, 1:] != vec[:, 1:]) & used
        n_vec_diff += bool(diff.any())
        n_rows += len(vec)
        n_rows_diff += int(diff.any(axis=1).sum())
        n_par += int(used.sum())
        n_par_diff += int(diff.sum())
        max_lv = max(max_lv, int(np.abs(true_vec[:, 1:] - vec[:, 1:])[used].max(initial=0)))
    t_unchecked = t_draw + t_vec
    r = np.array(ratios) if ratios else np.ones(1)
    n_failed = sum(failed.values())
    return {
        "n": n, "seconds": t_unchecked, "models_per_s": n / t_unchecked,
        "ms_per_model": 1000 * t_unchecked / n, **_spread(times), "ms_draw": 1000 * t_draw / n,
        "ms_parse_to_vector": 1000 * t_vec / n, "over_limits": over_limits,
        "check_ms_per_draw": 1000 * t_check / n,
        "fail_check_share": n_failed / n, "fail_reasons": dict(failed.most_common()),
        "passed": n_ok,
        "box": {"ratio_median": float(np.median(r)), "ratio_p90": float(np.quantile(r, 0.9)),
                "ratio_max": float(r.max()), "share_box_differs": float(np.mean(r > 1 + 1e-9)),
                "share_vectors_differ": n_vec_diff / max(n_ok, 1),
                "share_rows_differ": n_rows_diff / max(n_rows, 1),
                "share_params_differ": n_par_diff / max(n_par, 1),
                "max_level_diff": max_lv},
    }


def rates(seed: int, n_checked: int, n_unchecked: int) -> dict:
    """Both rates of one process and what the check says of the unchecked draws; printed."""
    _warm_up(seed)
    a = checked_rate(seed, n_checked) if n_checked else None
    b = unchecked_rate(seed, n_unchecked) if n_unchecked else None
    if a:
        print(f"(a) checked (draw until valid + solid + box + vector): {a['models_per_s']:.1f} "
              f"models/s of one process, {a['ms_per_model']:.1f} ms a model (median "
              f"{a['ms_p50']:.1f}, 90% {a['ms_p90']:.1f}, max {a['ms_max']:.0f}), "
              f"{a['draws_per_model']:.3f} draws a model ({a['n']} models)")
    if b:
        box = b["box"]
        print(f"(b) vectors only (draw + parse + to_vector): {b['models_per_s']:.1f} models/s "
              f"of one process, {b['ms_per_model']:.2f} ms a model (median {b['ms_p50']:.2f}, "
              f"90% {b['ms_p90']:.2f}, max {b['ms_max']:.0f}; draw {b['ms_draw']:.2f}, "
              f"parse + to_vector {b['ms_parse_to_vector']:.2f}; {b['over_limits']} of "
              f"{b['n']} over the format's limits)")
        print(f"    the check of the same draws: {b['check_ms_per_draw']:.1f} ms a draw; "
              f"{b['fail_check_share']:.2%} fail it: {b['fail_reasons'] or 'none'}")
        print(f"    analytic box / solid's box (largest corner), {b['passed']} that pass: median "
              f"{box['ratio_median']:.4f}, 90% {box['ratio_p90']:.4f}, max {box['ratio_max']:.4f}"
              f"; larger in {box['share_box_differs']:.2%}")
        print(f"    quantised, analytic box against the solid's: vectors differ "
              f"{box['share_vectors_differ']:.2%}, rows {box['share_rows_differ']:.2%}, used "
              f"parameters {box['share_params_differ']:.2%}, at most {box['max_level_diff']} "
              "levels")
    return {"checked": a, "unchecked": b}


def pool_rates(n: int, workers: int | None, kinds: tuple[bool, ...] = (True, False)) -> dict:
    """The stream's pool of ``n`` models made by :func:`deepcad_lit.data.stream.ensure_pool`
    (its worker processes), checked and vectors only, into a temporary folder; then what the
    DataModule does with it before training: open it and leave out the vectors of the fixed
    validation and test splits (here: the first 200 models of the fixed data's seed 0)."""
    from deepcad_lit.data.procedural import generate_model, model_rng
    from deepcad_lit.data.store import PackedStore
    from deepcad_lit.data.stream import excluded_ids

    held_out = [parse_json(generate_model(model_rng(0, i))).to_vector("release")
                for i in range(200)]
    out = {}
    for checked in kinds:
        with tempfile.TemporaryDirectory(prefix="stream-pool-") as tmp:
            t0 = time.perf_counter()
            path = ensure_pool(tmp, n, seed=0, checked=checked, workers=workers)
            made = time.perf_counter() - t0
            size = path.stat().st_size
            t0 = time.perf_counter()
            store = PackedStore(path)
            excluded = excluded_ids(store, held_out)
            opened = time.perf_counter() - t0
            report = json.loads((Path(tmp) / "stream_report.json").read_text())
        name = "checked" if checked else "vectors"
        out[name] = {"n": n, "workers": report["workers"], "seconds": made,
                     "models_per_s": n / made, "file_mib": size / 2**20,
                     "open_and_exclude_s": opened, "excluded_of_200": len(excluded),
                     "failures": len(report["failures"]), "rejections": report["rejections"]}
        print(f"pool of {n} ({name}) with {report['workers']} workers: {made:.1f} s "
              f"({n / made:.1f} models/s wall), {size / 2**20:.1f} MiB on disk; opened and the "
              f"200 held-out vectors left out in {opened:.2f} s ({len(excluded)} left out)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--out", type=Path, default=None, help="keep the data set here (resumes)")
    ap.add_argument("--no-vectors", action="store_true", help="skip building the decoded vectors")
    ap.add_argument("--reference-max-files", type=int, default=None)
    ap.add_argument("--checked", type=int, default=200, help="models for rate (a)")
    ap.add_argument("--unchecked", type=int, default=1000, help="draws for rate (b)")
    ap.add_argument("--pool", type=int, default=0,
                    help="also time the stream's pool of this many models (both kinds)")
    ap.add_argument("--pool-kind", choices=("both", "checked", "vectors"), default="both")
    ap.add_argument("--rates-only", action="store_true", help="skip the dataset (--n)")
    args = ap.parse_args()
    cpu = cpu_name()
    print(f"CPU: {cpu}, {os.cpu_count()} cores")
    figures = {"cpu": cpu, "seed": args.seed,
               "rates": rates(args.seed, args.checked, args.unchecked)}
    if args.pool:
        kinds = {"both": (True, False), "checked": (True,), "vectors": (False,)}
        figures["pool"] = pool_rates(args.pool, args.workers, kinds[args.pool_kind])
    if not args.rates_only:
        figures["dataset"] = dataset(args)
    print(json.dumps(figures))


def dataset(args) -> dict:
    """The dataset part: generate_dataset's speed, validity and statistics; printed."""
    with tempfile.TemporaryDirectory(prefix="procedural-") as tmp:
        out = args.out or Path(tmp)
        report = generate_dataset(out, args.n, seed=args.seed, workers=args.workers)
        results = [r for r in report["results"] if r.error is None]
        made = [r for r in results if r.tries is not None]
        out_figures = {"n": args.n, "workers": report["workers"],
                       "models_per_s": report["models_per_s"],
                       "first_draw_valid": report["first_draw_valid"],
                       "rejections": report["rejections"], "kept": len(results)}
        print(f"procedural: n={args.n} seed={args.seed} workers={report['workers']} -> {out}")
        if made:
            per_model = sum(r.seconds for r in made) / len(made)
            out_figures["ms_per_model_one_worker"] = per_model * 1000
            print(f"speed: {report['models_per_s']:.2f} models/s ({report['seconds']:.1f} s "
                  "wall for "
                  f"{len(made)} models; {per_model * 1000:.0f} ms of one worker per model)")
            print("first draws valid (raw rate before rejection): "
                  f"{report['first_draw_valid']:.2%} "
                  f"({report['draws']} draws for {len(made)} models)")
        else:
            print("speed: - (every model was already on disk)")
        print(f"rejected draws by reason: {report['rejections'] or 'none'}")
        print(f"models kept: {len(results)} / {args.n} ({len(results) / max(args.n, 1):.2%}); "
              f"failures: {report['failures'] or 'none'}")
        vectors = [read_vec(out / "cad_vec" / f"{r.id}.h5") for r in results]
        if not args.no_vectors and vectors:
            t0 = time.perf_counter()
            bad: Counter = Counter()
            for vec in vectors:
                try:
                    build_solid(vec)
                except CADError as e:
                    bad[e.reason.split(":", 1)[0]] += 1
            n_bad = sum(bad.values())
            out_figures["decoded_valid"] = 1 - n_bad / len(vectors)
            print(f"decoded vectors with a valid solid: {1 - n_bad / len(vectors):.2%} "
                  f"({dict(bad) or 'all valid'}; {time.perf_counter() - t0:.1f} s)")
        generated = vector_statistics(vectors)
        reference = SHARED / "deepcad" / "cad_json" / "0001"
        real = None
        if reference.is_dir():
            real = reference_statistics(reference, max_files=args.reference_max_files,
                                        workers=args.workers)
        else:
            print(f"(no real data at {reference}: the generated statistics alone)")
        print(format_comparison(generated, real))
        print("operations  generated: " + _mix(generated["operations"]))
        if real is not None:
            print("            real:      " + _mix(real["operations"]))
        print("extents     generated: " + _mix(generated["extent_types"]))
        if real is not None:
            print("            real:      " + _mix(real["extent_types"]))
    return out_figures


if __name__ == "__main__":
    main()
