"""Chamfer throughput and the cost of COV / MMD (deepcad_lit.metrics).

    .venv/bin/python benchmarks/metrics.py [--threads 2] [--points 2000] [--seconds 5]
                                           [--n-ref 100] [--n-gen 300] [--protocol]

Prints:

1. Chamfer pairs/s of ``--points``-point clouds: our ``pairwise_chamfer`` on ``--threads``
   threads (the compiled kernel where it builds; the torch path on ``--threads`` and on 1
   thread: its intra-op threads collapse when the cores are oversubscribed), and, timed in
   the same run, the release's method -- per pair, a scipy cKDTree of each cloud and a
   query both ways -- on one core (as the release ran it), with the ratio.
2. COV / MMD / JSD (:class:`GenerationMetrics`) of ``--n-ref`` reference and ``--n-gen``
   generated clouds: wall time and peak memory of ``compute()``, the peak resident set size
   (RSS, from the kernel's VmHWM after resetting it; torch's allocations are invisible to
   tracemalloc) above the RSS before it; then the time extrapolated to the release's
   protocol (1,000 x 3,000 clouds of 2,000 points, 3 repeats: 9 million pairs).
   ``--protocol`` runs the protocol's size itself (one repeat, hours on 2 cores).

The clouds are surface samples of random boxes, scaled into [-1, 1]^3 (brute force costs
the same whatever the shapes; the KD-tree's cost depends a little on them).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

from deepcad_lit.metrics import GenerationMetrics
from deepcad_lit.metrics import _native
from deepcad_lit.metrics import functional as F

PROTOCOL = dict(n_ref=1000, n_gen=3000, points=2000, repeats=3)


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


def timed_rate(run, pairs_per_call: int, seconds: float) -> float:
    """Pairs/s of ``run`` over at least ``seconds`` (one call at least, after a warm-up)."""
    run()
    calls, t0 = 0, time.perf_counter()
    while True:
        run()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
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
    args = parser.parse_args(argv)
    if args.protocol:
        args.n_ref, args.n_gen, args.points = (PROTOCOL["n_ref"], PROTOCOL["n_gen"],
                                               PROTOCOL["points"])
    torch.set_num_threads(args.threads)
    native = _native.load()
    print(f"torch {torch.__version__}, {args.threads} thread(s) of {os.cpu_count()} cores; "
          f"native kernel: " + ("yes" + (" (AVX2)" if native.deepcad_simd() else " (scalar)")
                                if native else f"no ({_native.unavailable_reason})"))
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
    for threads in sorted({args.threads, 1}, reverse=True):
        torch.set_num_threads(threads)
        if native:
            rates["native", threads] = timed_rate(
                lambda: F.pairwise_chamfer(a, b, backend="native"), 16 * 64, args.seconds)
            print(f"  ours, pairwise_chamfer native kernel, {threads} thread(s): "
                  f"{rates['native', threads]:9.0f}")
        rates["torch", threads] = timed_rate(
            lambda: F.pairwise_chamfer(a[:4], b[:8], backend="torch"), 32, args.seconds)
        print(f"  ours, pairwise_chamfer torch path,    {threads} thread(s): "
              f"{rates['torch', threads]:9.0f}")
    torch.set_num_threads(args.threads)
    rate_release = release_rate(a, b, args.seconds)
    if rate_release is None:
        print("  release (scipy cKDTree per pair): scipy not installed")
    else:
        print(f"  release, scipy cKDTree per pair,       1 thread:   {rate_release:9.0f}")
        best = "native" if native else "torch"
        note = (" (the release's method does ~190 pairs/s on an idle core)"
                if args.points == 2000 else "")
        print(f"  ours ({best}) / release, one core each, this run: "
              f"{rates[best, 1] / rate_release:.1f}x{note}")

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
    sys.stdout.flush()


if __name__ == "__main__":
    main()
