"""Chamfer throughput and the cost of COV / MMD (deepcad_lit.metrics).

    .venv/bin/python benchmarks/metrics.py [--threads 2] [--points 2000] [--seconds 5]
                                           [--n-ref 100] [--n-gen 300] [--protocol]
                                           [--keep-path]

First it takes every directory holding a C compiler (``$CC``, cc, gcc, clang, ...) off
``PATH`` and unsets ``CC`` (``--keep-path``: leaves them), so the figures are those of a
machine without one, and says which Chamfer path ran (``numba``: the compiled kernel of
``deepcad_lit.metrics._kernel``, with how long it took to compile or load from numba's
cache; ``torch`` where it does not load, with the reason). Then it prints:

1. Chamfer pairs/s of ``--points``-point clouds: our ``pairwise_chamfer`` on 1 thread and on
   ``--threads`` threads, the numba kernel and the torch path (whose intra-op threads
   collapse when the cores are oversubscribed), and, timed in the same run, the release's
   method -- per pair, a scipy cKDTree of each cloud and a query both ways -- on one core (as
   the release ran it), with the ratio.
2. COV / MMD / JSD (:class:`GenerationMetrics`) of ``--n-ref`` reference and ``--n-gen``
   generated clouds: wall time and peak memory of ``compute()``, the peak resident set size
   (RSS, from the kernel's VmHWM after resetting it; torch's allocations are invisible to
   tracemalloc) above the RSS before it; then the time extrapolated to the release's
   protocol (1,000 x 3,000 clouds of 2,000 points, 3 repeats: 9 million pairs).
   ``--protocol`` runs the protocol's size itself (one repeat, hours on 2 cores).

The clouds are surface samples of random boxes, scaled into [-1, 1]^3 (brute force costs
the same whatever the shapes; the KD-tree's cost depends a little on them).

The last line is one JSON object of the figures: ``cpu`` (the model name in /proc/cpuinfo),
``chamfer_path``, ``chamfer_pairs_per_s_1core`` (the path that ran, one thread), the other
rates, the COV / MMD cost and the kernel's load time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

import torch

from deepcad_lit.machine import cpu_name
from deepcad_lit.metrics import GenerationMetrics
from deepcad_lit.metrics import _kernel
from deepcad_lit.metrics import functional as F

PROTOCOL = dict(n_ref=1000, n_gen=3000, points=2000, repeats=3)
#: Names of C compilers taken off PATH (with ``$CC``).
COMPILERS = ("cc", "gcc", "clang", "c89", "c99", "tcc", "icc", "icx", "x86_64-linux-gnu-gcc",
             "aarch64-linux-gnu-gcc")


def compilers_on_path() -> list[str]:
    """The C compilers that ``PATH`` (and ``$CC``) lead to."""
    names = [os.environ["CC"]] if os.environ.get("CC") else []
    return [found for name in (*names, *COMPILERS) if (found := shutil.which(name))]


def drop_compilers_from_path() -> list[str]:
    """Take every directory holding a C compiler off ``PATH`` and unset ``CC``; returns the
    directories dropped."""
    os.environ.pop("CC", None)
    kept, dropped = [], []
    for d in os.environ.get("PATH", "").split(os.pathsep):
        has = d and any(shutil.which(name, path=d) for name in COMPILERS)
        (dropped if has else kept).append(d)
    os.environ["PATH"] = os.pathsep.join(kept)
    return dropped


def box_surface_clouds(n: int, points: int, seed: int) -> torch.Tensor:
    """(n, points, 3): points uniform on the faces of random boxes (by face, not area)."""
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(n, points, 3, generator=g) * 2 - 1
    axis = torch.randint(0, 3, (n, points, 1), generator=g)
    side = torch.randint(0, 2, (n, points, 1), generator=g).float() * 2 - 1
    p.scatter_(2, axis, side)
    half = torch.rand(n, 1, 3, generator=g) * 0.8 + 0.2
    shift = (torch.rand(n, 1, 3, generator=g) * 2 - 1) * (1 - half)
    return p * half + shift


#: Pairs per second of process CPU time of the last :func:`timed_rate` (on one thread, the
#: rate an idle core would give: it does not count the time other processes took the core).
last_cpu_rate = float("nan")


def timed_rate(run, pairs_per_call: int, seconds: float) -> float:
    """Pairs/s (wall clock) of ``run`` over at least ``seconds`` (one call at least, after a
    warm-up); sets :data:`last_cpu_rate`."""
    global last_cpu_rate
    run()
    calls, t0, c0 = 0, time.perf_counter(), time.process_time()
    while True:
        run()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            last_cpu_rate = calls * pairs_per_call / max(time.process_time() - c0, 1e-9)
            return calls * pairs_per_call / elapsed


def release_rate(a: torch.Tensor, b: torch.Tensor, seconds: float) -> float | None:
    """The release's Chamfer: per pair, cKDTree of each cloud, nearest queries both ways."""
    try:
        from scipy.spatial import cKDTree
    except ImportError:
        return None
    a_np, b_np = a.double().numpy(), b.double().numpy()

    def one_pair(i: int = 0) -> float:
        x, y = a_np[i % len(a_np)], b_np[i % len(b_np)]
        d_xy, _ = cKDTree(y).query(x, k=1, workers=1)
        d_yx, _ = cKDTree(x).query(y, k=1, workers=1)
        return float((d_xy ** 2).mean() + (d_yx ** 2).mean())

    counter = iter(range(10 ** 9))
    return timed_rate(lambda: one_pair(next(counter)), 1, seconds)


def rss_bytes(field: str) -> int | None:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False where it cannot be."""
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
            f.write("5")
        return True
    except OSError:
        return False


def generation_cost(n_ref: int, n_gen: int, points: int, chunk: int, backend: str
                    ) -> tuple[float, int | None, dict]:
    """(seconds, peak RSS above the start in bytes or None, values) of one compute()."""
    reference = box_surface_clouds(n_ref, points, seed=1)
    generated = box_surface_clouds(n_gen, points, seed=2)
    metric = GenerationMetrics(chunk=chunk, backend=backend)
    metric.update(generated, reference)
    del reference, generated
    exact = reset_peak_rss()
    before = rss_bytes("VmRSS")
    t0 = time.perf_counter()
    values = metric.compute()
    seconds = time.perf_counter() - t0
    peak = rss_bytes("VmHWM")
    extra = peak - before if exact and peak is not None and before is not None else None
    return seconds, extra, {k: float(v) for k, v in values.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch / kernel threads")
    parser.add_argument("--points", type=int, default=2000, help="points per cloud")
    parser.add_argument("--seconds", type=float, default=5.0, help="time per throughput")
    parser.add_argument("--n-ref", type=int, default=100, help="reference clouds")
    parser.add_argument("--n-gen", type=int, default=300, help="generated clouds")
    parser.add_argument("--chunk", type=int, default=64, help="pairwise_chamfer tile size")
    parser.add_argument("--backend", default="auto", choices=F.BACKENDS,
                        help="backend of the COV / MMD run")
    parser.add_argument("--protocol", action="store_true",
                        help="COV / MMD at the protocol's size (1000 x 3000 x 2000 points)")
    parser.add_argument("--keep-path", action="store_true",
                        help="leave C compilers on PATH (default: take them off first)")
    args = parser.parse_args(argv)
    if args.protocol:
        args.n_ref, args.n_gen, args.points = (PROTOCOL["n_ref"], PROTOCOL["n_gen"],
                                               PROTOCOL["points"])
    dropped = [] if args.keep_path else drop_compilers_from_path()
    compilers = compilers_on_path()
    torch.set_num_threads(args.threads)
    kernel = _kernel.describe()            # loads (compiles, or reads numba's cache) now
    path = kernel["path"]
    print(f"cpu: {cpu_name()}; torch {torch.__version__}, {args.threads} thread(s) of "
          f"{os.cpu_count()} cores")
    print("C compiler on PATH: " + (", ".join(compilers) if compilers else "none")
          + (f" (took {', '.join(dropped)} off PATH)" if dropped else ""))
    if path == "torch":
        print(f"Chamfer path: torch (numba kernel unavailable: {kernel['reason']})")
    else:
        how = "loaded from numba's cache" if kernel["from_cache"] else "compiled"
        print(f"Chamfer path: numba {kernel['numba']} kernel, {how} in {kernel['load_s']:.2f} s"
              f" (cache: {kernel['cache_dir'] or 'none, compiled in every process'})")
    try:
        print(f"load average: {' '.join(f'{x:.1f}' for x in os.getloadavg())} "
              "(timings on a shared machine are rough)")
    except OSError:
        pass

    # 1. Chamfer throughput.
    a = box_surface_clouds(16, args.points, seed=3)
    b = box_surface_clouds(64, args.points, seed=4)
    print(f"\nChamfer distance, {args.points}-point clouds (pairs/s):")
    rates: dict[tuple[str, int], float] = {}
    cpu_rates: dict[str, float] = {}
    for threads in sorted({args.threads, 1}):
        torch.set_num_threads(threads)
        if path == "numba":
            rates["numba", threads] = timed_rate(
                lambda: F.pairwise_chamfer(a, b, backend="numba"), 16 * 64, args.seconds)
            cpu_rates.setdefault("numba", last_cpu_rate)
            print(f"  ours, pairwise_chamfer numba kernel, {threads} thread(s): "
                  f"{rates['numba', threads]:9.0f}")
        rates["torch", threads] = timed_rate(
            lambda: F.pairwise_chamfer(a[:4], b[:8], backend="torch"), 32, args.seconds)
        cpu_rates.setdefault("torch", last_cpu_rate)
        print(f"  ours, pairwise_chamfer torch path,   {threads} thread(s): "
              f"{rates['torch', threads]:9.0f}")
    print("  per second of CPU time, 1 thread (what an idle core gives): "
          + ", ".join(f"{name} {rate:.0f}" for name, rate in cpu_rates.items()))
    torch.set_num_threads(args.threads)
    rate_release = release_rate(a, b, args.seconds)
    if rate_release is None:
        print("  release (scipy cKDTree per pair): scipy not installed")
    else:
        print(f"  release, scipy cKDTree per pair,      1 thread:   {rate_release:9.0f}")
        note = (" (the release's method does ~190 pairs/s on an idle core)"
                if args.points == 2000 else "")
        print(f"  ours ({path}) / release, one core each, this run: "
              f"{rates[path, 1] / rate_release:.1f}x{note}")

    # 2. COV / MMD / JSD.
    n_pairs = args.n_ref * args.n_gen
    print(f"\nCOV / MMD / JSD of {args.n_ref} reference x {args.n_gen} generated clouds "
          f"({n_pairs:,} pairs), backend {args.backend}:")
    seconds, extra, values = generation_cost(args.n_ref, args.n_gen, args.points, args.chunk,
                                             args.backend)
    memory = "n/a" if extra is None else f"{extra / 2 ** 20:.0f} MiB"
    print(f"  compute(): {seconds:.1f} s ({n_pairs / seconds:.0f} pairs/s), peak RSS above "
          f"the start: {memory}")
    print("  values: " + ", ".join(f"{k} {v:.4f}" for k, v in values.items()))
    protocol_pairs = PROTOCOL["n_ref"] * PROTOCOL["n_gen"] * PROTOCOL["repeats"]
    scale = (PROTOCOL["points"] / args.points) ** 2
    hours = protocol_pairs / (n_pairs / seconds) * scale / 3600
    inputs = (PROTOCOL["n_ref"] + PROTOCOL["n_gen"]) * PROTOCOL["points"] * 3 * 4
    print(f"  extrapolated (cost ~ N x M points) to the protocol ({protocol_pairs:,} pairs of "
          f"{PROTOCOL['points']}-point clouds): {hours:.2f} h on {args.threads} threads "
          f"(target < 3 h); memory: the clouds ({inputs / 2 ** 20:.0f} MiB) plus the "
          f"tile buffers above, independent of the set sizes")

    figures = {
        "cpu": cpu_name(), "threads": args.threads, "points": args.points,
        "c_compiler_on_path": bool(compilers), "chamfer_path": path,
        "chamfer_pairs_per_s_1core": round(rates[path, 1], 1),
        "chamfer_pairs_per_cpu_s_1core": round(cpu_rates[path], 1),
        f"chamfer_pairs_per_s_{args.threads}threads": round(rates[path, args.threads], 1),
        **{f"{name}_pairs_per_s_{t}thread{'s' if t > 1 else ''}": round(rate, 1)
           for (name, t), rate in sorted(rates.items())},
        "release_pairs_per_s_1core": None if rate_release is None else round(rate_release, 1),
        "kernel_load_s": None if path == "torch" else round(kernel["load_s"], 3),
        "kernel_from_cache": kernel.get("from_cache"),
        "kernel_unavailable_reason": kernel.get("reason"),
        "cov_mmd_backend": args.backend, "cov_mmd_pairs": n_pairs,
        "cov_mmd_seconds": round(seconds, 2), "cov_mmd_pairs_per_s": round(n_pairs / seconds, 1),
        "cov_mmd_peak_rss_mib": None if extra is None else round(extra / 2 ** 20, 1),
        "protocol_hours_extrapolated": round(hours, 3),
        **{f"value_{k}": v for k, v in values.items()},
    }
    print(json.dumps(figures))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
