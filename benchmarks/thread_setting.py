"""What telling torch its thread count costs: the main job's training step, side by side in
fresh processes, with torch's own threads, after ``torch.set_num_threads(N)`` at that same
count, and after ``threads=N`` as the tasks take it (:func:`deepcad_lit.machine.choose_threads`).

    .venv/bin/python benchmarks/thread_setting.py [--rounds 2] [--steps 60] [--warmup 10]

Each arm runs in a fresh Python process (the setting is process-wide), the arms taking turns
``--rounds`` times; each process trains ``--warmup`` + ``--steps`` steps of the main job's
recipe (``+experiment=main``: fp32, batch 64, Adam, clipping 1.0; eq. 3 through
``CADAutoencoder.model_step``) on real models of ../shared/data's ``cad_json/0001`` (random
sequences where it is absent: ``benchmarks/train_step.py``'s ``real_vectors``), and reports
the mean milliseconds a step after the warm-up. The arms:

- ``torch``: nothing called (what the main job does on a quiet machine: ``threads=auto``);
- ``set``: ``torch.set_num_threads(N)`` with N torch's own count (what ``threads=N`` did
  before ``machine.set_threads``);
- ``choose``: ``choose_threads(N)`` (``threads=N`` now: torch is not told a count it has).

N is torch's own count in the parent (2 on these machines). The figure of each arm is its
best round (the least disturbed). Prints each round, the CPU, the ratio of each arm to
``torch``; the last line is one JSON object (``ms_per_step`` {arm: best}, ``rounds`` {arm:
[...]}, ``ratio_set``, ``ratio_choose``, ``threads``, ``cpu``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("torch", "set", "choose")

CHILD = r"""
import json, sys, time
import torch
arm, n, steps, warmup = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
if arm == "set":
    torch.set_num_threads(n)
elif arm == "choose":
    from deepcad_lit.machine import choose_threads
    choose_threads(n)
import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
sys.path.insert(0, sys.argv[5] + "/benchmarks")
from train_step import real_vectors
with initialize_config_dir(config_dir=sys.argv[5] + "/conf", version_base=None):
    cfg = compose("config", overrides=["+experiment=main"])
torch.manual_seed(0)
model = instantiate(cfg.model)
opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
raw = real_vectors(640)
arr = torch.as_tensor(np.stack([model.representation.encode(v) for v in raw]))
cmds, args = arr[..., 0].long(), arr[..., 1:]
gen = torch.Generator().manual_seed(0)
def step():
    idx = torch.randint(0, len(cmds), (64,), generator=gen)
    loss = model.model_step({"command": cmds[idx], "args": args[idx]}, rows_only=True).losses["loss"]
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()
for _ in range(warmup):
    step()
t = time.perf_counter()
for _ in range(steps):
    step()
print(json.dumps({"arm": arm, "ms": (time.perf_counter() - t) / steps * 1e3,
                  "threads": torch.get_num_threads()}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=10)
    ns = parser.parse_args()

    import torch

    from deepcad_lit.machine import cpu_name
    n = torch.get_num_threads()
    cpu = cpu_name()
    print(f"CPU: {cpu}; torch {torch.__version__}, its own threads: {n}")
    rounds: dict[str, list[float]] = {arm: [] for arm in ARMS}
    for r in range(ns.rounds):
        order = ARMS if r % 2 == 0 else ARMS[::-1]
        for arm in order:
            out = subprocess.run([sys.executable, "-c", CHILD, arm, str(n), str(ns.steps),
                                  str(ns.warmup), str(ROOT)], capture_output=True, text=True)
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            if out.returncode != 0 or not lines:
                sys.exit(f"arm {arm} failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
            row = json.loads(lines[-1])
            rounds[arm].append(round(row["ms"], 1))
            print(f"round {r + 1} {arm:>6}: {row['ms']:.1f} ms a step ({row['threads']} threads)")
    best = {arm: min(v) for arm, v in rounds.items()}
    for arm in ARMS[1:]:
        print(f"{arm} / torch: {best[arm] / best['torch']:.3f}")
    print(json.dumps({"ms_per_step": best, "rounds": rounds,
                      "ratio_set": round(best["set"] / best["torch"], 3),
                      "ratio_choose": round(best["choose"] / best["torch"], 3),
                      "threads": n, "steps": ns.steps, "warmup": ns.warmup, "cpu": cpu}))


if __name__ == "__main__":
    main()
