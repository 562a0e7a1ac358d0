"""The procedural generator: speed, valid share, and its statistics beside the real data's.

    .venv/bin/python benchmarks/procedural.py [--n 500] [--seed 0] [--workers N] [--out DIR]
                                              [--no-vectors] [--reference-max-files K]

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
  plus the operation and extent-type mixes.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

from deepcad_lit.cad.errors import CADError
from deepcad_lit.cad.h5io import read_vec
from deepcad_lit.cad.solid import build_solid
from deepcad_lit.data.procedural import (format_comparison, generate_dataset, reference_statistics,
                                         vector_statistics)

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))


def _mix(counts: dict) -> str:
    total = max(sum(counts.values()), 1)
    return ", ".join(f"{k.replace('FeatureOperation', '').replace('FeatureExtentType', '')} {v / total:.1%}"
                     for k, v in counts.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--out", type=Path, default=None, help="keep the data set here (resumes)")
    ap.add_argument("--no-vectors", action="store_true", help="skip building the decoded vectors")
    ap.add_argument("--reference-max-files", type=int, default=None)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="procedural-") as tmp:
        out = args.out or Path(tmp)
        report = generate_dataset(out, args.n, seed=args.seed, workers=args.workers)
        results = [r for r in report["results"] if r.error is None]
        made = [r for r in results if r.tries is not None]
        print(f"procedural: n={args.n} seed={args.seed} workers={report['workers']} -> {out}")
        if made:
            per_model = sum(r.seconds for r in made) / len(made)
            print(f"speed: {report['models_per_s']:.2f} models/s ({report['seconds']:.1f} s wall for "
                  f"{len(made)} models; {per_model * 1000:.0f} ms of one worker per model)")
            print(f"first draws valid (raw rate before rejection): {report['first_draw_valid']:.2%} "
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
            print(f"decoded vectors with a valid solid: {1 - n_bad / len(vectors):.2%} "
                  f"({dict(bad) or 'all valid'}; {time.perf_counter() - t0:.1f} s)")
        generated = vector_statistics(vectors)
        reference = SHARED / "deepcad" / "cad_json" / "0001"
        real = None
        if reference.is_dir():
            real = reference_statistics(reference, max_files=args.reference_max_files, workers=args.workers)
        else:
            print(f"(no real data at {reference}: the generated statistics alone)")
        print(format_comparison(generated, real))
        print("operations  generated: " + _mix(generated["operations"]))
        if real is not None:
            print("            real:      " + _mix(real["operations"]))
        print("extents     generated: " + _mix(generated["extent_types"]))
        if real is not None:
            print("            real:      " + _mix(real["extent_types"]))


if __name__ == "__main__":
    main()
