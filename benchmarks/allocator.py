"""Training steps with glibc's default allocator against ``keep_freed_memory`` (what every
``python -m deepcad_lit`` job now sets), side by side in one run, each in a fresh process.

    .venv/bin/python benchmarks/allocator.py [--threads 1] [--steps 3]

Measured, per allocator: the PointNet++ encoder of ``+experiment=pc2cad_cpu`` (forward, MSE,
backward, Adam) at batch 128 on 2,048-point clouds, and the autoencoder
(``model=autoencoder_release``) at batch 64 on random valid sequences: seconds a step (the
best of ``--steps`` after one warm-up), the kernel (sys) and user CPU seconds and the minor
page faults a step. Prints a table with the CPU's name; the last line is one JSON object:
``pc2cad_step_s_default``, ``pc2cad_step_s_tuned``, ``pc2cad_speedup``, the same for ``ae``,
the sys seconds and faults of each, ``threads``, ``cpu``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(threads: int, steps: int) -> dict:
    import resource

    import torch

    from deepcad_lit.machine import keep_freed_memory
    tuned = keep_freed_memory()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    out = {"tuned": tuned}

    def measure(step) -> dict:
        step()
        best = None
        for _ in range(steps):
            r0 = resource.getrusage(resource.RUSAGE_SELF)
            t0 = time.perf_counter()
            step()
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            row = {"step_s": wall, "sys_s": r1.ru_stime - r0.ru_stime,
                   "user_s": r1.ru_utime - r0.ru_utime, "faults": r1.ru_minflt - r0.ru_minflt}
            if best is None or wall < best["step_s"]:
                best = row
        return best

    from deepcad_lit.models import PointNet2Encoder
    net = PointNet2Encoder(out_dim=256, centres=(512, 256, 128), radii=(0.1, 0.2, 0.4), k=16,
                           mlps=((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 256, 512)),
                           head=(256, 256))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    clouds = torch.rand(128, 2048, 3) * 1.5 - 0.75
    target = torch.rand(128, 256) * 2 - 1

    def pc2cad_step():
        opt.zero_grad()
        torch.nn.functional.mse_loss(net(clouds), target).backward()
        opt.step()
    out["pc2cad"] = measure(pc2cad_step)

    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["model=autoencoder_release"])
    model = instantiate(cfg.model)
    model.train()
    ae_opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    import numpy as np
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from train_step import random_vectors          # the same random valid sequences
    vecs = torch.from_numpy(random_vectors(64, np.random.default_rng(0))).long()
    batch = {"command": vecs[..., 0], "args": vecs[..., 1:]}

    def ae_step():
        ae_opt.zero_grad()
        model.model_step(batch, rows_only=True).losses["loss"].backward()
        ae_opt.step()
    out["ae"] = measure(ae_step)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ns = parser.parse_args()
    if ns.child:
        print(json.dumps(child(ns.threads, ns.steps)))
        return
    from deepcad_lit.machine import cpu_name
    results = {}
    for name, value in (("default", "default"), ("tuned", "")):
        env = {**os.environ, "DEEPCAD_MALLOC": value, "OMP_NUM_THREADS": str(ns.threads)}
        proc = subprocess.run([sys.executable, __file__, "--child", "--threads",
                               str(ns.threads), "--steps", str(ns.steps)], cwd=ROOT, env=env,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"the {name} run failed:\n{proc.stderr[-2000:]}")
        results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    cpu = cpu_name()
    print(f"machine: {cpu}, {os.cpu_count()} cores; torch threads {ns.threads}; best of "
          f"{ns.steps} steps after a warm-up, each allocator in a fresh process")
    print(f"{'step':<36} {'allocator':<18} {'s/step':>7} {'sys s':>6} {'user s':>7} "
          f"{'faults':>9}")
    summary = {"threads": ns.threads, "cpu": cpu}
    for job, label in (("pc2cad", "PointNet++ (pc2cad_cpu), batch 128"),
                       ("ae", "autoencoder (release), batch 64")):
        for name in ("default", "tuned"):
            r = results[name][job]
            allocator = "glibc default" if name == "default" else "keep_freed_memory"
            print(f"{label:<36} {allocator:<18} {r['step_s']:7.2f} {r['sys_s']:6.2f} "
                  f"{r['user_s']:7.2f} {r['faults']:9d}")
            summary.update({f"{job}_step_s_{name}": r["step_s"],
                            f"{job}_sys_s_{name}": r["sys_s"], f"{job}_faults_{name}": r["faults"]})
        summary[f"{job}_speedup"] = (results["default"][job]["step_s"]
                                     / results["tuned"][job]["step_s"])
        print(f"{'':<36} {'speed-up':<18} x{summary[f'{job}_speedup']:.2f}")
    summary["tuned_applied"] = results["tuned"]["tuned"]
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
