"""Evaluation rate (kernel + sampling + CD, models/s) and the representation's floor.

    .venv/bin/python benchmarks/evaluate_ae.py [--n 48] [--workers N] [--floor-n 200]
                                               [--no-floor] [--cache-dir DIR]

Data: the real models of ../shared/data cad_json/0001, converted here (``load_json`` +
``to_vector``); a model beyond the limits is left out, as the converter leaves it out.

1. Rate: ``--n`` models (``--n 1000`` for the issue's figure), each ground-truth vector
   scored as its own prediction against its JSON shape, exactly as ``task=evaluate_ae``
   does (two solids and two clouds a model, then the Chamfer distance), with no cloud cache,
   on ``--workers`` processes (default all cores). Prints models/s of the whole evaluation.
2. Floor: the ``release`` vectors of ``--floor-n`` converted models (0: all of them) against
   their own unquantised JSON shapes -- median / mean / trimmed CD x 10^3 and the invalid
   ratio (the release's own code gave median 0.54, mean 1.31 over 1,393 models) -- and the
   same for the ``faithful`` vectors (full atan2 azimuth). Clouds are cached in
   ``--cache-dir`` (default ``.cache/clouds``), so a rerun only scores.
3. The release's protocol on ``release_protocol/`` (``--protocol-dir``): our ACC_cmd,
   ACC_param and invalid count against the figures the release's own code computed on the
   same 69 result files (``expected.json``), and the files whose verdict differs.

Every figure is scored by the release's protocol (the tables'), the strict reading beside
it, each labelled (for ground truths scored as their own predictions the two agree). The
last line is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from deepcad_lit.cad import CADFormatError, load_json
from deepcad_lit.cad.workers import default_workers
from deepcad_lit.tasks.evaluate_ae import evaluate_predictions
from deepcad_lit.data.results import Prediction

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))


def converted_models(json_dir: Path, encoding: str, limit: int | None) -> list[Prediction]:
    """Ground-truth vectors of the first ``limit`` convertible models, as perfect predictions."""
    out = []
    for path in sorted(json_dir.glob("*.json")):
        try:
            vec = load_json(path).to_vector(encoding)
        except CADFormatError:
            continue
        out.append(Prediction(f"{json_dir.name}/{path.stem}", vec, vec, path))
        if limit and len(out) == limit:
            break
    return out


PROTOCOLS = ("release", "strict")


def describe(name: str, s: dict) -> str:
    cd = (f"median {s['cd_median_x1e3']:.3f}, mean {s['cd_mean_x1e3']:.3f}, trimmed mean "
          f"{s['cd_trimmed_mean_x1e3']:.3f}" if s["cd_models"] else "no pairs")
    name = f"{name} [{s.get('protocol_label', 'release protocol')}]"
    return (f"{name:28s} {s['models']:5d} models: CD x 10^3 {cd} (over {s['cd_models']}); "
            f"invalid {100 * s['invalid_ratio']:.2f}% ({s['invalid']}: "
            f"{s['invalid_by_reason']}); ground truth invalid {s['gt_invalid']} "
            f"{s['gt_invalid_by_reason'] or ''}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json-dir", type=Path, default=SHARED / "deepcad" / "cad_json" / "0001")
    ap.add_argument("--n", type=int, default=48, help="models for the rate")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per solid")
    ap.add_argument("--floor-n", type=int, default=200, help="models for the floor (0: all)")
    ap.add_argument("--no-floor", action="store_true", help="measure the rate only")
    ap.add_argument("--cache-dir", type=Path, default=ROOT / ".cache" / "clouds")
    ap.add_argument("--protocol-dir", type=Path, default=SHARED / "deepcad" / "release_protocol",
                    help="result files and the release's figures on them")
    args = ap.parse_args()
    if not args.json_dir.is_dir():
        raise SystemExit(f"no data: {args.json_dir} is absent; pass --json-dir")
    workers = default_workers() if args.workers is None else args.workers

    preds = converted_models(args.json_dir, "release", args.n)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as no_cache:       # a cold run: every solid is built
        report = evaluate_predictions(preds, gt_json=args.json_dir, workers=workers,
                                      timeout=args.timeout, cache_dir=no_cache,
                                      protocols=PROTOCOLS)
    wall = time.perf_counter() - t0
    s = report["summary"]
    print(f"rate: {len(preds)} models (2 solids + 2 clouds + 1 CD each) on {workers} workers: "
          f"{len(preds) / wall:.2f} models/s ({wall:.1f}s: kernel + sampling "
          f"{s['seconds_clouds']:.1f}s, CD {s['seconds_cd']:.1f}s, reading/ACC the rest)")
    for name in PROTOCOLS:
        print(describe("release", report["protocols"][name]["summary"]))
    result = {"benchmark": "evaluate_ae", "workers": workers, "rate_models": len(preds),
              "models_per_s": len(preds) / wall}

    if not args.no_floor:
        for encoding in ("release", "faithful"):
            preds = converted_models(args.json_dir, encoding, args.floor_n or None)
            t0 = time.perf_counter()
            report = evaluate_predictions(preds, gt_json=args.json_dir, workers=workers,
                                          timeout=args.timeout, cache_dir=args.cache_dir,
                                          progress=True, protocols=PROTOCOLS)
            for name in PROTOCOLS:
                print(describe(encoding, report["protocols"][name]["summary"])
                      + f" [{time.perf_counter() - t0:.0f}s]")
            s = report["summary"]
            result[f"floor_{encoding}"] = {"models": s["models"],
                                           "cd_median_x1e3": s["cd_median_x1e3"],
                                           "cd_mean_x1e3": s["cd_mean_x1e3"],
                                           "invalid_ratio": s["invalid_ratio"]}
        print("(the release's own code, release vectors: median 0.54, mean 1.31 over 1,393 "
              "models)")
    if (args.protocol_dir / "expected.json").is_file():
        result["release_protocol"] = release_protocol(args.protocol_dir, workers, args.timeout)
    print(json.dumps(result))


def release_protocol(folder: Path, workers: int, timeout: float) -> dict:
    """Our scoring of the release's 69 result files beside the release's own figures."""
    from deepcad_lit.data.results import load_predictions

    expected = json.loads((folder / "expected.json").read_text())["predictions"]
    preds, _ = load_predictions(folder / "predictions")
    report = evaluate_predictions(preds, gt_points="vec", workers=workers, timeout=timeout,
                                  protocols=PROTOCOLS)
    s = report["summary"]
    differ = [Path(r["file"]).name for r in report["rows"]
              if r["valid"] != expected["per_file"][Path(r["file"]).name].startswith("ok")]
    print(f"release protocol on {folder.name}/ ({s['models']} files): ACC_cmd "
          f"{s['acc_cmd']!r} (the release's {expected['acc_cmd']!r}), ACC_param "
          f"{s['acc_param']!r} ({expected['acc_param']!r}); invalid {s['invalid']} (the "
          f"release's {expected['invalid']}); verdicts that differ: {differ or 'none'}")
    t = report["protocols"]["strict"]["summary"]
    print(f"  strict reading of the same files: ACC_cmd {t['acc_cmd']:.6f}, ACC_param "
          f"{t['acc_param']:.6f}, invalid {t['invalid']}")
    return {"acc_cmd": s["acc_cmd"], "acc_param": s["acc_param"], "invalid": s["invalid"],
            "release_acc_cmd": expected["acc_cmd"], "release_acc_param": expected["acc_param"],
            "release_invalid": expected["invalid"], "verdicts_differ": differ,
            "strict": {"acc_cmd": t["acc_cmd"], "acc_param": t["acc_param"],
                       "invalid": t["invalid"]}}


if __name__ == "__main__":
    main()
