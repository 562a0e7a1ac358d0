"""``task=pc2cad`` on scan-like files of held-out models: a mesh (.stl) and a noisy point
scan (.ply) of each, in a frame of their own (millimetres, anywhere), to STEP files that are
read back.

    .venv/bin/python benchmarks/pc2cad_scans.py --ckpt PC2CAD.ckpt [--data shared0001] \\
        [--models 3] [--out DIR]

For the first ``--models`` test ids of the data whose ground-truth JSON builds (sorted ids):
the solid of the JSON (normalised as the dataset is), scaled by a factor in [20, 80] and moved
by up to 100 in each axis (a part in millimetres, off the origin), written as ``ID.stl``; and
4,000 points sampled on it with noise along the normal of up to 0.02 of the normalised frame
(the supplement's noisy setting, at the part's scale), written as ``ID_scan.ply`` (points only,
as a scanner gives). Then ``python -m deepcad_lit task=pc2cad input=DIR/in ckpt=CKPT out=DIR/out``
in a fresh process, and every ``.step`` it wrote is read back with build123d.

Prints a row per input (valid, the STEP's faces and volume, the Chamfer distance of its surface
to the input mesh's in the input's frame divided by the square of the part's scale -- in the
normalised frame's units, x 10^3 -- and the pictures: ``out/NAME.png``, the input points beside
the solid). The last line is one JSON object: ``inputs``, ``step_files``, ``step_read_back``,
``rows`` and ``cpu``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def test_models(data: str, k: int) -> list[tuple[str, Path]]:
    """(id, JSON path) of the first ``k`` test ids whose JSON builds a solid."""
    from hydra.utils import instantiate

    from deepcad_lit.cad.json_io import load_json
    from deepcad_lit.cad.solid import build_solid
    from deepcad_lit.data.results import find_gt_json

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from equal_budget import compose_config

    cfg = compose_config(["task=evaluate_pc2cad", f"data={data}"])
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    root = Path(cfg.data.convert_from)
    found = []
    for mid in sorted(dm.split_ids["test"]):
        path = find_gt_json(root, mid)
        if path is None:
            continue
        try:
            build_solid(load_json(path).normalize(), str(path))
        except Exception as e:                     # the kernel refuses some ground truths
            print(f"{mid}: ground truth does not build ({type(e).__name__}: {e}); skipped")
            continue
        found.append((mid, path))
        if len(found) == k:
            break
    return found


def write_inputs(models: list[tuple[str, Path]], folder: Path) -> list[dict]:
    import trimesh

    from deepcad_lit.cad.json_io import load_json
    from deepcad_lit.cad.points import to_trimesh
    from deepcad_lit.cad.solid import build_solid

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    made = []
    for mid, path in models:
        name = mid.replace("/", "_")
        mesh = to_trimesh(build_solid(load_json(path).normalize(), str(path)))
        scale = float(rng.uniform(20, 80))
        shift = rng.uniform(-100, 100, 3)
        mesh.apply_scale(scale)
        mesh.apply_translation(shift)
        mesh.export(folder / f"{name}.stl")
        pts, faces = trimesh.sample.sample_surface(mesh, 4000, seed=1)
        normals = mesh.face_normals[faces]
        pts = pts + normals * rng.uniform(-0.02, 0.02, (len(pts), 1)) * scale
        trimesh.PointCloud(pts).export(folder / f"{name}_scan.ply")
        for stem in (name, f"{name}_scan"):
            made.append({"id": mid, "name": stem, "mesh": mesh, "scale": scale})
    return made


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    import torch

    from deepcad_lit.metrics.functional import chamfer_distance
    return float(chamfer_distance(torch.as_tensor(a[None], dtype=torch.float32),
                                  torch.as_tensor(b[None], dtype=torch.float32))[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ckpt", required=True, help="a checkpoint of task=train_pc2cad")
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--models", type=int, default=3)
    parser.add_argument("--out", default=None, help="default: logs/pc2cad_scans/<time>")
    parser.add_argument("--workers", type=int, default=None,
                        help="task=pc2cad's workers (default: all cores)")
    ns = parser.parse_args()
    import trimesh

    from deepcad_lit.cad.points import sample_points
    from deepcad_lit.cad.render import _import_step
    from deepcad_lit.machine import cpu_name

    out = Path(ns.out or ROOT / "logs" / "pc2cad_scans" /
               time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    inputs = write_inputs(test_models(ns.data, ns.models), out / "in")
    cmd = [sys.executable, "-m", "deepcad_lit", "task=pc2cad", f"input={out / 'in'}",
           f"ckpt={Path(ns.ckpt).resolve()}", f"out={out / 'out'}", f"hydra.run.dir={out}",
           *([f"workers={ns.workers}"] if ns.workers is not None else [])]
    print("$ " + " ".join(cmd), flush=True)
    code = subprocess.run(cmd, cwd=ROOT).returncode
    report = {}
    if (out / "out" / "report.json").is_file():
        report = {Path(f["input"]).stem: f for f in
                  json.loads((out / "out" / "report.json").read_text())["files"]}
    rows = []
    for item in inputs:
        step = out / "out" / f"{item['name']}.step"
        told = report.get(item["name"], {})
        row = {"id": item["id"], "input": item["name"], "step": step.is_file(),
               "status": told.get("status"), "reason": told.get("reason"),
               "png": str(out / "out" / f"{item['name']}.png")}
        if step.is_file():
            try:
                shape = _import_step(str(step))
                row.update(read_back=True, faces=len(shape.faces()),
                           volume=float(shape.volume))
                ours = sample_points(shape, 2000, seed=0)
                ref = np.asarray(trimesh.sample.sample_surface(item["mesh"], 2000, seed=0)[0])
                row["cd_x1e3"] = 1e3 * chamfer(ours, ref) / item["scale"] ** 2
            except Exception as e:
                row.update(read_back=False, reason=f"{type(e).__name__}: {e}")
        rows.append(row)
        print(f"{item['name']:<28} STEP {'yes' if row['step'] else 'no ':<3} "
              f"read back {row.get('read_back', '-')!s:<5} faces {row.get('faces', '-')!s:>4} "
              f"CD x1e3 {row.get('cd_x1e3', float('nan')):7.2f}   picture {row['png']}"
              + (f"   ({row['status']}: {row['reason']})" if row.get("reason") else ""))
    result = {"inputs": len(inputs), "step_files": sum(r["step"] for r in rows),
              "step_read_back": sum(bool(r.get("read_back")) for r in rows),
              "rows": rows, "cpu": cpu_name(), "ckpt": str(ns.ckpt), "exit_code": code}
    print(json.dumps(result))
    sys.exit(code)


if __name__ == "__main__":
    main()
