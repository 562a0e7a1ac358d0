"""Random generation end to end: noise -> generator -> decoder -> vectors -> solids -> STEP,
STL and PNG, models/s, on one worker and on all cores side by side in one run.

    .venv/bin/python benchmarks/generate.py --ckpt LGAN.ckpt [--n 64] [--workers N]

``--ckpt``: a latent GAN checkpoint (``task=train_lgan`` writes ``checkpoints/lgan.ckpt``);
default: the newest ``lgan.ckpt`` under ``logs/``. Each run generates ``--n`` models into a
fresh temporary folder with :func:`deepcad_lit.tasks.generate.generate` (the code of
``task=generate``), so nothing is cached between them. The one-worker run is the baseline.
Prints the CPU, models/s, the share of time in decoding vs building + writing, the valid share;
the last line is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from deepcad_lit.cad.workers import default_workers, warm_up
from deepcad_lit.tasks.generate import generate, load_generator
from deepcad_lit.tasks.main import machine

ROOT = Path(__file__).resolve().parents[1]


def newest_gan() -> Path | None:
    found = sorted((ROOT / "logs").rglob("lgan.ckpt"), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ckpt", type=Path, default=None)
    parser.add_argument("--n", type=int, default=64)
    parser.add_argument("--workers", type=int, default=default_workers())
    args = parser.parse_args()
    ckpt = args.ckpt or newest_gan()
    if ckpt is None or not ckpt.is_file():
        raise SystemExit("no latent GAN checkpoint: pass --ckpt (task=train_lgan writes one)")
    warm_up()
    m = machine()
    print(f"CPU: {m['cpu']} ({m['cores']} cores, AMX {m['amx']}), torch {m['torch']}")
    gan, ae = load_generator(ckpt)
    figures = {"cpu": m["cpu"], "cores": m["cores"], "n": args.n, "ckpt": str(ckpt)}
    for label, workers in (("1 worker (baseline)", 1), (f"{args.workers} workers", args.workers)):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            report = generate(gan, ae, Path(tmp) / "out", args.n, seed=0, workers=workers,
                              gallery_n=0, progress=False)
            seconds = time.perf_counter() - t0
        rate = args.n / seconds
        print(f"{label:>22}: {rate:6.2f} models/s ({seconds:.1f}s for {args.n}: decode "
              f"{report['seconds_decode']:.1f}s, build + STEP/STL/PNG "
              f"{report['seconds_build']:.1f}s), valid {report['valid']}/{report['drawn']}")
        key = "one_worker" if workers == 1 else "all_cores"
        figures[f"models_per_s_{key}"] = rate
        figures[f"valid_share_{key}"] = report["valid_share"]
    figures["speedup"] = figures["models_per_s_all_cores"] / figures["models_per_s_one_worker"]
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
