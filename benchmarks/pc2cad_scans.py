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

Prints a row per input: valid, the STEP's faces and volume; how the placed solid fits the
scan: its bounding box against the scan's (``extent_ratio``, the solid's extent over the scan's
per axis; ``centre_offset``, the distance between the two boxes' centres over the scan's
largest extent); the Chamfer distance of its surface to the input mesh's in the input's frame
divided by the square of the part's scale (``cd_x1e3``: in the normalised frame's units, x
10^3); beside it ``cd_dataset_x1e3``, the same model's Chamfer distance from its dataset-frame
cloud, as ``task=evaluate_pc2cad`` scores it (2,048 points on the ground truth, put in the
frame the checkpoint was trained in, encoded, decoded by the release's rules, against the
ground truth in the dataset frame: the frame's cost is the ratio of the two; both decoded by
``--decode``, default ``rules``, the task's); and the
pictures: ``out/NAME.png``, the input points beside the solid, both in the scan's frame.
The last line is one JSON object: ``inputs``, ``step_files``, ``step_read_back``, ``summary``
(per kind of input, ``stl`` and ``ply``: STEP files read back, the medians of ``cd_x1e3`` and
of ``cd_dataset_x1e3`` over the same models and their ratio, the median box errors), ``rows``,
``frame`` (the checkpoint's) and ``cpu``; with ``--time-each``, ``seconds_per_input`` (each
input through task=pc2cad's job alone, in process, the model loaded once) and
``seconds_median``.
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
        for stem, kind, box in ((name, "stl", mesh.bounds),
                                (f"{name}_scan", "ply", np.stack([pts.min(0), pts.max(0)]))):
            made.append({"id": mid, "name": stem, "kind": kind, "mesh": mesh, "scale": scale,
                         "box": np.asarray(box, np.float64),
                         "path": folder / f"{stem}.{'stl' if kind == 'stl' else 'ply'}"})
    return made


def box_fit(placed: np.ndarray, scan: np.ndarray) -> dict:
    """How a placed solid's box (2, 3) fits the scan's: the ratio of their extents per axis
    and the offset of their centres over the scan's largest extent."""
    extent = scan[1] - scan[0]
    return {"extent_ratio": ((placed[1] - placed[0]) / extent).tolist(),
            "centre_offset": float(np.linalg.norm(placed.mean(0) - scan.mean(0))
                                   / extent.max())}


def dataset_frame_reference(ckpt: str, models: list[tuple[str, Path]],
                            workers: int | None, decode: str = "rules") -> dict[str, dict]:
    """{id: valid, reason, cd_dataset_x1e3}: each model's prediction from its dataset-frame
    cloud (module doc), in process (the solids in the fault-isolated workers)."""
    from deepcad_lit.cad.errors import CADFormatError
    from deepcad_lit.cad.frame import frame_cloud
    from deepcad_lit.cad.json_io import load_json
    from deepcad_lit.cad.points import sample_points, sample_points_normals
    from deepcad_lit.cad.sequence import generated_rows
    from deepcad_lit.cad.solid import build_solid
    from deepcad_lit.cad.workers import sample_clouds
    from deepcad_lit.tasks.pc2cad import Input, encode, load_model

    model = load_model(ckpt)
    fit_options, index = fit_setup(ckpt, model, decode, workers)
    items, truth = [], {}
    for mid, path in models:
        solid = build_solid(load_json(path).normalize(), str(path))
        cloud = frame_cloud(sample_points_normals(solid, 2048, seed=0), model.cloud_frame)
        items.append(Input(Path(path), mid, points=cloud[:, :3].astype(np.float32),
                           normals=cloud[:, 3:]))
        truth[mid] = np.asarray(sample_points(solid, 2000, seed=0))
    encode(model, items, decode=decode, fit_options=fit_options, index=index)
    out, vectors = {}, {}
    for it in items:
        try:
            vectors[it.name] = generated_rows(it.vec, "release", it.name)
        except CADFormatError as e:
            out[it.name] = {"valid": False, "reason": e.reason}
    for mid, r in sample_clouds(vectors, n_points=2000, seed=0, workers=workers).items():
        out[mid] = {"valid": r.valid, "reason": r.reason,
                    **({"cd_dataset_x1e3": 1e3 * chamfer(r.points, truth[mid])}
                       if r.valid else {})}
    return out


def fit_setup(ckpt: str, model, decode: str, workers: int | None):
    """(FitOptions, retrieval index) as task=pc2cad makes them for ``decode=fit`` (the
    defaults of conf/fit/default.yaml, the index beside the checkpoint); (None, None) else."""
    if decode != "fit":
        return None, None
    import yaml

    from deepcad_lit.data.retrieval import index_path
    from deepcad_lit.lit.fit import FitOptions, load_index
    defaults = yaml.safe_load((ROOT / "conf" / "fit" / "default.yaml").read_text())
    return (FitOptions.from_config(defaults, workers=workers),
            load_index(index_path(ckpt), model.hparams["ae_sha256"]))


def time_each(ckpt: str, inputs: list[Path], out: Path, decode: str,
              workers: int | None) -> list[float]:
    """Seconds of task=pc2cad's job for each input on its own (read, encode, decode, build,
    STEP, PNG; the model loaded once before, the kernel's workers warmed)."""
    from deepcad_lit.cad.workers import warm_up
    from deepcad_lit.tasks.pc2cad import load_model, pc2cad

    warm_up()
    model = load_model(ckpt)
    fit_options, index = fit_setup(ckpt, model, decode, workers)
    seconds = []
    for path in inputs:
        t0 = time.perf_counter()
        pc2cad(model, [path], out, ckpt=ckpt, workers=workers, overwrite=True, progress=False,
               decode=decode, fit_options=fit_options, index=index)
        seconds.append(time.perf_counter() - t0)
    return seconds


def summarize(rows: list[dict]) -> dict:
    """Per kind of input: STEP files read back, median CDs (scan frame / dataset frame, the
    same models) and their ratio, the median box errors."""
    out = {}
    for kind in ("stl", "ply"):
        mine = [r for r in rows if r["kind"] == kind]
        back = [r for r in mine if r.get("read_back")]
        both = [r for r in back if r.get("cd_dataset_x1e3") is not None]
        med = (lambda xs: float(np.median(xs)) if xs else None)
        scan_cd = med([r["cd_x1e3"] for r in both])
        data_cd = med([r["cd_dataset_x1e3"] for r in both])
        out[kind] = {
            "inputs": len(mine), "step_read_back": len(back),
            "cd_median_x1e3": med([r["cd_x1e3"] for r in back]),
            "cd_median_x1e3_same_models": scan_cd, "cd_dataset_median_x1e3": data_cd,
            "cd_ratio": scan_cd / data_cd if scan_cd is not None and data_cd else None,
            "models_in_ratio": len(both),
            "extent_error_median": med([max(abs(x - 1) for x in r["extent_ratio"])
                                        for r in back]),
            "centre_offset_median": med([r["centre_offset"] for r in back])}
    return out


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    import torch

    from deepcad_lit.metrics.functional import chamfer_distance
    return float(chamfer_distance(torch.as_tensor(a[None], dtype=torch.float32),
                                  torch.as_tensor(b[None], dtype=torch.float32))[0])


def report_frame(out: Path) -> str | None:
    """The checkpoint's frame, as task=pc2cad's report.json gives it."""
    path = out / "out" / "report.json"
    return json.loads(path.read_text()).get("frame") if path.is_file() else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ckpt", required=True, help="a checkpoint of task=train_pc2cad")
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--models", type=int, default=3)
    parser.add_argument("--out", default=None, help="default: logs/pc2cad_scans/<time>")
    parser.add_argument("--workers", type=int, default=None,
                        help="task=pc2cad's workers (default: all cores)")
    parser.add_argument("--decode", default="fit", choices=("fit", "rules", "argmax"),
                        help="task=pc2cad's decode, also for the dataset-frame reference "
                             "(default: fit, the task's)")
    parser.add_argument("--time-each", action="store_true",
                        help="also time task=pc2cad's job on each input alone (in process, "
                             "the model loaded once): seconds_per_input and their median")
    ns = parser.parse_args()
    import trimesh
    from build123d import import_step

    from deepcad_lit.cad.frame import solid_box
    from deepcad_lit.cad.points import sample_points
    from deepcad_lit.machine import cpu_name

    out = Path(ns.out or ROOT / "logs" / "pc2cad_scans" /
               time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    models = test_models(ns.data, ns.models)
    inputs = write_inputs(models, out / "in")
    cmd = [sys.executable, "-m", "deepcad_lit", "task=pc2cad", f"input={out / 'in'}",
           f"ckpt={Path(ns.ckpt).resolve()}", f"out={out / 'out'}", f"hydra.run.dir={out}",
           f"decode={ns.decode}",
           *([f"workers={ns.workers}"] if ns.workers is not None else [])]
    print("$ " + " ".join(cmd), flush=True)
    code = subprocess.run(cmd, cwd=ROOT).returncode
    report = {}
    if (out / "out" / "report.json").is_file():
        report = {Path(f["input"]).stem: f for f in
                  json.loads((out / "out" / "report.json").read_text())["files"]}
    reference = dataset_frame_reference(ns.ckpt, models, ns.workers, ns.decode)
    rows = []
    for item in inputs:
        step = out / "out" / f"{item['name']}.step"
        told = report.get(item["name"], {})
        ref = reference.get(item["id"], {})
        row = {"id": item["id"], "input": item["name"], "kind": item["kind"],
               "step": step.is_file(), "status": told.get("status"),
               "reason": told.get("reason"), "png": str(out / "out" / f"{item['name']}.png"),
               "cd_dataset_x1e3": ref.get("cd_dataset_x1e3"),
               "dataset_reason": ref.get("reason")}
        if step.is_file():
            try:
                shape = import_step(str(step))
                if shape is None or not shape.faces():
                    raise ValueError("no shape in the STEP file")
                row.update(read_back=True, faces=len(shape.faces()),
                           volume=float(shape.volume),
                           **box_fit(np.stack(solid_box(shape)), item["box"]))
                ours = sample_points(shape, 2000, seed=0)
                truth = np.asarray(trimesh.sample.sample_surface(item["mesh"], 2000, seed=0)[0])
                row["cd_x1e3"] = 1e3 * chamfer(ours, truth) / item["scale"] ** 2
            except Exception as e:
                row.update(read_back=False, reason=f"{type(e).__name__}: {e}")
        rows.append(row)
        ratio = "/".join(f"{x:.2f}" for x in row.get("extent_ratio", [])) or "-"
        nan = float("nan")
        print(f"{item['name']:<28} STEP {'yes' if row['step'] else 'no ':<3} "
              f"read back {row.get('read_back', '-')!s:<5} faces {row.get('faces', '-')!s:>4} "
              f"box x/y/z {ratio:<14} centre off {row.get('centre_offset', nan):5.3f} "
              f"CD x1e3 {row.get('cd_x1e3', nan):7.2f} (dataset frame "
              f"{row['cd_dataset_x1e3'] if row['cd_dataset_x1e3'] is not None else nan:7.2f})"
              f"   picture {row['png']}"
              + (f"   ({row['status']}: {row['reason']})" if row.get("reason") else ""))
    summary = summarize(rows)
    timing = {}
    if ns.time_each:
        seconds = time_each(str(ns.ckpt), [item["path"] for item in inputs], out / "timed",
                            ns.decode, ns.workers)
        timing = {"seconds_per_input": seconds, "seconds_median": float(np.median(seconds))}
        print(f"task=pc2cad on one input at a time ({ns.decode} decode): median "
              f"{timing['seconds_median']:.1f} s, max {max(seconds):.1f} s over {len(seconds)}")
    for kind, s in summary.items():
        print(f"{kind}: {s['step_read_back']} of {s['inputs']} read back; median CD x1e3 in "
              f"the scan's frame {s['cd_median_x1e3_same_models']}, from the dataset-frame "
              f"clouds {s['cd_dataset_median_x1e3']} ({s['models_in_ratio']} models with "
              f"both; ratio {s['cd_ratio']})")
    result = {"inputs": len(inputs), "step_files": sum(r["step"] for r in rows),
              "step_read_back": sum(bool(r.get("read_back")) for r in rows),
              "summary": summary, "frame": report_frame(out), "rows": rows, "cpu": cpu_name(),
              "ckpt": str(ns.ckpt), "decode": ns.decode, "exit_code": code, **timing}
    print(json.dumps(result))
    sys.exit(code)


if __name__ == "__main__":
    main()
