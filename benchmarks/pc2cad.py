"""Speed of point cloud to CAD on CPU: the PointNet++ encoder, its sampling and grouping, and
``task=pc2cad`` end to end.

    .venv/bin/python benchmarks/pc2cad.py [--threads 1] [--ckpt PATH] [--files 6] [--quick]

Prints, with the CPU's name (/proc/cpuinfo) and the torch thread count:

- encoder forward (eval, no grad) ms per cloud of 2048 points at batch 1 and 128, for the
  supplement's configuration (conf/model/pc2cad.yaml) and the CPU one
  (conf/experiment/pc2cad_cpu.yaml); training step (forward + MSE + backward + Adam) ms per
  cloud at batch 32 for both;
- farthest point sampling (2048 -> 512) and ball query (512 centres, r 0.1, k 32) ms per
  cloud at batch 1 and 128;
- ``task=pc2cad`` seconds per file: in process (read, normalise, encode, decode, build the
  solid, STEP, PNG; the model loaded once, 1 worker), and the CLI's wall time per call (a
  fresh process: imports and the model's load included). ``--ckpt``: a checkpoint of
  task=train_pc2cad (default: the newest under logs/pc2cad0001/train/checkpoints); without
  one these are skipped. The files are meshes and scans of procedural models (generated into
  a temporary folder).

The last line is one JSON object of every figure. Figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from deepcad_lit.machine import cpu_name
from deepcad_lit.models import PointNet2Encoder
from deepcad_lit.models.pointnet2 import ball_query, farthest_point_sample, gather_points

ROOT = Path(__file__).resolve().parents[1]
PAPER = dict(centres=(512, 256, 128), radii=(0.1, 0.2, 0.4), k=32,
             mlps=((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 512, 1024)),
             head=(512, 256))
CPU = dict(PAPER, k=16, mlps=((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 256, 512)),
           head=(256, 256))


def clouds(b: int, n: int = 2048, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * 1.5 - 0.75


def timed(fn, repeat: int = 1) -> float:
    """Best of ``repeat`` wall times of ``fn()`` in seconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def encoder_figures(name: str, config: dict, quick: bool) -> dict:
    torch.manual_seed(0)
    net = PointNet2Encoder(out_dim=256, **config).eval()
    out = {"parameters": sum(p.numel() for p in net.parameters())}
    with torch.no_grad():
        net(clouds(1))                                              # warm-up
        for b in ((1, 32) if quick else (1, 128)):
            x = clouds(b)
            out[f"forward_ms_per_cloud_b{b}"] = 1e3 * timed(lambda: net(x), 3 if b == 1 else 1) / b
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    x, target = clouds(32), torch.rand(32, 256) * 2 - 1

    def step():
        opt.zero_grad()
        torch.nn.functional.mse_loss(net(x), target).backward()
        opt.step()
    step()
    out["train_step_ms_per_cloud_b32"] = 1e3 * timed(step) / 32
    print(f"encoder {name:6s} {out['parameters']:>9,d} parameters: forward " +
          ", ".join(f"{v:.1f} ms/cloud at batch {k.rsplit('b', 1)[1]}" for k, v in out.items()
                    if k.startswith("forward")) +
          f"; training step {out['train_step_ms_per_cloud_b32']:.1f} ms/cloud at batch 32")
    return out


def sampling_figures(quick: bool) -> dict:
    out = {}
    for b in ((1, 32) if quick else (1, 128)):
        x = clouds(b)
        out[f"fps_ms_per_cloud_b{b}"] = 1e3 * timed(lambda: farthest_point_sample(x, 512),
                                                    3 if b == 1 else 1) / b
        centres = gather_points(x, farthest_point_sample(x, 512))
        out[f"ball_query_ms_per_cloud_b{b}"] = 1e3 * timed(
            lambda: ball_query(x, centres, 0.1, 32), 3 if b == 1 else 1) / b
        print(f"batch {b:3d}: farthest point sampling 2048 -> 512 "
              f"{out[f'fps_ms_per_cloud_b{b}']:.2f} ms/cloud, ball query (512 centres, r 0.1, "
              f"k 32) {out[f'ball_query_ms_per_cloud_b{b}']:.2f} ms/cloud")
    return out


def default_ckpt() -> Path | None:
    found = sorted((ROOT / "logs" / "pc2cad0001" / "train" / "checkpoints").glob("epoch_*.ckpt"),
                   key=os.path.getmtime)
    return found[-1] if found else None


def make_inputs(folder: Path, n_files: int) -> list[Path]:
    """Meshes (.stl) and scans (.ply) of procedural models, at other scales and places."""
    import trimesh

    from deepcad_lit.cad import parse_json
    from deepcad_lit.cad.points import to_trimesh
    from deepcad_lit.cad.solid import build_solid
    from deepcad_lit.data import procedural as P

    rng = np.random.default_rng(0)
    files, i = [], 0
    while len(files) < n_files:
        doc = P.generate_model(P.model_rng(7, i))
        i += 1
        mesh = to_trimesh(build_solid(parse_json(doc, f"model {i}").to_vector()))
        mesh.apply_scale(float(rng.uniform(10, 100)))
        mesh.apply_translation(rng.uniform(-50, 50, 3))
        if len(files) % 2 == 0:
            path = folder / f"model{i:03d}.stl"
            mesh.export(path)
        else:
            path = folder / f"scan{i:03d}.ply"
            trimesh.PointCloud(trimesh.sample.sample_surface(mesh, 4000, seed=i)[0]).export(path)
        files.append(path)
    return files


def end_to_end(ckpt: Path, n_files: int) -> dict:
    from deepcad_lit.tasks.pc2cad import load_model, pc2cad

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "in").mkdir()
        files = make_inputs(tmp / "in", n_files)
        model = load_model(ckpt)
        t0 = time.perf_counter()
        items = pc2cad(model, files, tmp / "out", ckpt=str(ckpt), workers=1, progress=False)
        seconds = time.perf_counter() - t0
        done = sum(it.status == "done" for it in items)
        env = {**os.environ, "DEEPCAD_ROOT": str(ROOT)}
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "deepcad_lit", "task=pc2cad",
                               f"input={files[0]}", f"ckpt={ckpt}", "workers=1",
                               "progress=false", f"hydra.run.dir={tmp / 'cli'}"],
                              cwd=ROOT, env=env, capture_output=True, text=True)
        cli = time.perf_counter() - t0
    out = {"files": n_files, "solids": done, "seconds_per_file_in_process": seconds / n_files,
           "seconds_cli_one_file": cli, "cli_ok": proc.returncode == 0}
    print(f"task=pc2cad: {seconds / n_files:.2f} s/file in process over {n_files} files "
          f"({done} with a solid), {cli:.1f} s for one file through the CLI (a fresh process)"
          + ("" if proc.returncode == 0 else f" -- the CLI failed: {proc.stderr[-500:]}"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--ckpt", type=Path, default=None)
    ap.add_argument("--files", type=int, default=6)
    ap.add_argument("--quick", action="store_true", help="batch 32 instead of 128")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU: {cpu_name()}; torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    result = {"cpu": cpu_name(), "threads": torch.get_num_threads()}
    result["encoder_paper"] = encoder_figures("paper", PAPER, args.quick)
    result["encoder_cpu"] = encoder_figures("cpu", CPU, args.quick)
    result["sampling"] = sampling_figures(args.quick)
    ckpt = args.ckpt or default_ckpt()
    if ckpt is None:
        print("task=pc2cad: skipped (no checkpoint: --ckpt PATH)")
    else:
        result["pc2cad"] = end_to_end(ckpt, args.files)
        result["pc2cad"]["ckpt"] = str(ckpt)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
