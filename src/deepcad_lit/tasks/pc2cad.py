"""``task=pc2cad``: a scan or a mesh in, a CAD model out (PointNet++ -> z -> the decoder).

    python -m deepcad_lit task=pc2cad input=FILE_OR_FOLDER ckpt=PATH [out=DIR]

``input``: a ``.ply``, ``.xyz``, ``.npy`` point cloud or a ``.stl`` / ``.obj`` mesh (sampled
uniformly by area), at any scale and position, or a folder of such files (a progress bar; a
bad file is reported and skipped, the others done). ``ckpt``: a checkpoint of
``task=train_pc2cad`` (it names its autoencoder; ``ae_ckpt=PATH`` if that has moved).

The frame (:mod:`deepcad_lit.cad.frame`, written down there once). A scan comes in its own
position and scale. With ``normalize=bbox`` (default) it is mapped into the box frame,
``(p - c) * s``: ``c`` the centre of its bounding box, ``s`` the factor that makes its largest
half-extent 0.75 -- the frame the encoder's training clouds were put in
(``points.frame=bbox``, which the checkpoint records). The decoder makes its model in the
DeepCAD normalised frame (not centred), so the solid is placed back through its own bounding
box: its box centred on the scan's with the scan's largest extent
(:func:`deepcad_lit.cad.frame.place_solid`), and the STEP file lies where the scan does, in
its units. A checkpoint trained on dataset-frame clouds (one that records no frame) still
runs the same way, with a warning: its encoder never saw a centred cloud, so its solids are
often invalid or off; retrain it (task=train_pc2cad, points.frame=bbox, the default).
The decode (``decode``): ``fit`` (default, ours) makes candidate vectors -- the rules decode of
z, the training models nearest to z in the autoencoder's latent space (the retrieval index
beside the checkpoint, ``index=PATH`` elsewhere), z with noise, the decoder's next most
probable vectors -- builds each in the workers, places it on the input as below, and keeps
the one nearest the input cloud in Chamfer distance (:mod:`deepcad_lit.lit.fit`; its options
are the ``fit`` group of ``conf/task/pc2cad.yaml``: ``fit.candidates``, ``fit.time_limit``
seconds per input, ``fit.sources``...). ``rules`` writes the most probable vector whose
commands pass the release's command rules (:func:`deepcad_lit.lit.decoding.decode_rules`: a
row after an extrusion that is not SOL, a circle among other curves, an extrusion of nothing
-- what most argmax predictions of a point cloud that build nothing break); ``argmax`` the
paper's, every row's most probable command. ``normalize=none`` takes the input as it is,
already in the checkpoint's frame, and writes the solid as decoded (the DeepCAD frame).
``n_points`` points (2048) are read from each file (a larger cloud subsampled, a smaller one
topped up by repetition, seeded by ``seed``).

Outputs per input ``NAME.EXT`` in ``out`` (default: the run dir), each written atomically:

- ``NAME.h5``: ``vec`` (N, 17) int64, the CAD vector (normalised frame, up to its EOS;
  ``read_vec`` reads it), ``z`` (d_z,), ``points`` (n, 3) float32 the input as the encoder
  read it; attributes ``input``, ``center``, ``scale`` (the scan's frame), ``frame`` (the
  checkpoint's), ``normalize``, ``ckpt``, ``valid``, ``reason``, ``decode``, for a solid
  ``solid_box`` (its (2, 3) box as decoded) and ``placed_box`` (as written), and for
  ``decode=fit`` ``fit_cd`` (the kept candidate's Chamfer distance to the input in the box
  frame; NaN where none built), ``fit_source`` (which candidate won), ``fit_candidates`` and
  ``fit_built`` (how many were made and built);
- ``NAME.step``: the solid in the input's frame (absent where the vector makes no solid),
  built from the decoded rows by the release's rules (``protocol=release``, as
  ``task=generate``: sketch rows after the last extrusion dropped; ``protocol=strict``: the
  rows as decoded);
- ``NAME.py`` (``code=true``, the default): the build123d script that rebuilds the STEP
  file's solid (:mod:`deepcad_lit.cad.code`): the decoded model in the normalised frame,
  its parameters named, then scaled and moved onto the input as the STEP file is;
- ``NAME.png``: the input points beside the solid as written, both in the input's frame,
  each framed whole and the pair at one scale where their sizes allow (the caption says where
  not; a placeholder with the reason where there is no solid);

and ``report.json`` (every input: done, invalid with the kernel's reason, or bad with the
reader's). Solids are built, exported and drawn in the fault-isolated workers of
:mod:`deepcad_lit.cad.workers` (a model that hangs or crashes the kernel fails alone). A rerun
skips inputs whose ``.h5`` exists and was written with the same ``decode`` (``overwrite=true``
redoes them all).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from deepcad_lit.cad.atomic import atomic_path, write_text
from deepcad_lit.cad.frame import DATASET, BoxFrame
from deepcad_lit.data.pointclouds import FORMATS, PointCloudInputError, read_point_cloud
from deepcad_lit.progress import progress_bar
from deepcad_lit.runs.pc2cad import load_model

log = logging.getLogger(__name__)

REPORT_NAME = "report.json"
PNG_SIZE = 256


@dataclass
class Input:
    """One input file on its way through the job."""

    path: Path
    name: str                                   # the outputs' stem
    points: np.ndarray | None = None            # (n, 3) in the encoder's frame
    normals: np.ndarray | None = None
    frame: BoxFrame | None = None               # the input's frame (identity: normalize=none)
    boxes: np.ndarray | None = None             # (4, 3): the solid's box as decoded, placed
    z: np.ndarray | None = None
    vec: np.ndarray | None = None
    fit: Any = None                             # decode=fit: the FitChoice (lit/fit.py)
    status: str = "pending"                     # done | invalid | bad | skipped
    reason: str = ""
    outputs: dict[str, str] = field(default_factory=dict)


def list_inputs(path: str | os.PathLike) -> list[Path]:
    """``path`` itself, or the files of a folder (sorted; hidden and temp files left out;
    every other file is taken, so one of an unknown kind is reported, not silently passed)."""
    path = Path(path)
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.is_file() and not p.name.startswith("."))
    if not path.exists():
        raise FileNotFoundError(f"input {path} does not exist")
    return [path]


def output_names(paths: list[Path]) -> list[str]:
    """The outputs' stem of each input: its stem, or ``stem_ext`` where two inputs share one."""
    stems = [p.stem for p in paths]
    return [p.stem if stems.count(p.stem) == 1 else f"{p.stem}_{p.suffix.lstrip('.').lower()}"
            for p in paths]


def prepare_input(item: Input, n_points: int, seed: int, normalize: str) -> None:
    """Read one file into ``item``, in the box frame (``normalize=bbox``) or as it is
    (``none``); raises PointCloudInputError."""
    pts, normals = read_point_cloud(item.path, n_points=n_points, seed=seed)
    if normalize == "bbox":
        frame = BoxFrame.fit(pts)
    elif normalize == "none":
        frame = BoxFrame.identity()
    else:
        raise ValueError(f"normalize={normalize!r}: expected bbox or none")
    item.points = frame.to_frame(pts).astype(np.float32)
    item.normals, item.frame = normals, frame


def encode(model, items: list[Input], device: str = "cpu", batch_size: int = 32,
           decode: str = "fit", fit_options=None, index=None, progress: bool = False) -> None:
    """z and the vector ``decode`` makes of it of every prepared item (in batches): ``fit``
    the best fit among candidates, each built and checked against the item's points
    (:func:`deepcad_lit.lit.fit.fit_decode`, with ``fit_options`` and the retrieval
    ``index``), ``rules`` or ``argmax`` the decoder's own
    (:meth:`~deepcad_lit.lit.pc2cad.PointCloudEncoderModule.decode_vectors`)."""
    import torch

    from deepcad_lit.data.results import cut_at_eos
    from deepcad_lit.lit.fit import FitOptions, fit_decode

    for lo in range(0, len(items), batch_size):
        chunk = items[lo:lo + batch_size]
        clouds = []
        for it in chunk:
            normals = it.normals if it.normals is not None else np.zeros_like(it.points)
            clouds.append(np.concatenate([it.points, normals], axis=1))
        batch = torch.as_tensor(np.stack(clouds), dtype=torch.float32, device=device)
        with torch.no_grad():
            z = model(batch)
            if decode == "fit":
                choices = fit_decode(model, batch.cpu(), fit_options or FitOptions(), index,
                                     z=z, progress=progress)
                vecs = np.stack([c.vec for c in choices])
            else:
                choices = [None] * len(chunk)
                vecs = model.decode_vectors(z, decode).cpu().numpy()
        for it, zi, v, choice in zip(chunk, z.cpu().numpy(), vecs, choices):
            it.z, it.vec, it.fit = zi, cut_at_eos(v).astype(np.int64), choice


def write_vector_file(path: Path, item: Input, ckpt: str, valid: bool, reason: str,
                      frame: str, normalize: str, decode: str) -> None:
    import h5py

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("vec", data=item.vec)
        f.create_dataset("z", data=item.z.astype(np.float32))
        f.create_dataset("points", data=item.points.astype(np.float32))
        f.attrs.update({"input": str(item.path), "center": item.frame.center,
                        "scale": item.frame.scale, "frame": frame, "normalize": normalize,
                        "ckpt": str(ckpt), "valid": valid, "reason": reason,
                        "decode": decode})
        if item.fit is not None:
            f.attrs.update(item.fit.attrs())
        if valid and item.boxes is not None:
            f.attrs.update({"solid_box": item.boxes[:2], "placed_box": item.boxes[2:]})


def _written_by(path: Path, decode: str) -> bool:
    """Whether ``path`` (an output's NAME.h5) exists and was written with ``decode`` (a file
    without the attribute is older than the option: the argmax); unreadable: False."""
    import h5py

    if not path.exists():
        return False
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("decode", "argmax")) == decode
    except OSError:
        return False


# --- in the workers ------------------------------------------------------------------------

def build_export_job(payload: dict, n_points: int, seed: int) -> np.ndarray:
    """A :data:`deepcad_lit.cad.workers.CloudJob`: build the solid of ``payload["vec"]`` (its
    rows read by ``payload["protocol"]``, as task=generate reads a decoded latent:
    :func:`deepcad_lit.cad.sequence.generated_rows`), place it in the input's frame
    (``payload["place"]`` true: on the input's box, :func:`deepcad_lit.cad.frame.place_solid`
    with the frame ``center`` / ``scale``; false: as decoded), write the STEP file, its
    script (``payload["py"]``, where given) and the PNG (the input points,
    ``payload["points"]`` taken out of that frame, beside the placed solid at one scale).
    Returns (4, 3): the solid's box as decoded (2 rows), then as written."""
    del n_points, seed
    from deepcad_lit.cad.artifacts import write_code
    from deepcad_lit.cad.code import Placement
    from deepcad_lit.cad.frame import placement, solid_box
    from deepcad_lit.cad.render import (pair_gallery, render_points_framed, render_solid_framed,
                                        save_png)
    from deepcad_lit.cad.sequence import generated_rows
    from deepcad_lit.cad.solid import construct, export_step

    rows = generated_rows(np.asarray(payload["vec"]), payload.get("protocol", "release"),
                          payload["name"])
    solid, construction = construct(rows, payload["name"])
    frame = BoxFrame(np.asarray(payload["center"], np.float64), float(payload["scale"]))
    moved = placement(solid, frame) if payload.get("place", False) else None
    placed = solid.scale(moved[0]).translate(moved[1]) if moved else solid
    size = int(payload.get("size", PNG_SIZE))
    points, points_frame = render_points_framed(frame.from_frame(payload["points"]), size=size)
    model, model_frame = render_solid_framed(placed, size=size)
    picture = pair_gallery([points], [model], captions=[payload["name"]],
                           left_label="input points", right_label="CAD model",
                           left_frames=[points_frame], right_frames=[model_frame])
    export_step(placed, payload["step"])
    if payload.get("py"):
        write_code(construction, payload["py"], source=f"{payload['name']} (decoded)",
                   placement=Placement(*moved) if moved else None)
    save_png(picture, payload["png"])
    return np.concatenate([np.stack(solid_box(solid)), np.stack(solid_box(placed))]
                          ).astype(np.float32)


def _failure_png(item: Input, reason: str, path: Path, size: int = PNG_SIZE) -> None:
    from deepcad_lit.cad.render import pair_gallery, placeholder, render_points, save_png
    save_png(pair_gallery([render_points(item.frame.from_frame(item.points), size=size)],
                          [placeholder(f"no solid: {reason}", size)], captions=[item.name],
                          left_label="input points", right_label="CAD model"), path)


def build_all(payloads: dict[str, dict], workers: int | None, timeout: float | None,
              progress: bool) -> dict:
    """{name: CloudResult} of :func:`build_export_job` on every payload, in the pool."""
    from deepcad_lit.cad.workers import default_workers, run_jobs

    names = list(payloads)
    results: dict = {}
    with progress_bar("solids + STEP + PNG", len(names),
                      enabled=progress and bool(names)) as update:

        def done(index: int, result) -> None:
            results[names[index]] = result
            update(advance=1)

        run_jobs([payloads[n] for n in names], build_export_job, 1, 0,
                 default_workers() if workers is None else int(workers), timeout, done)
    return results


# --- the job -------------------------------------------------------------------------------

def pc2cad(model, inputs: list[Path], out: str | os.PathLike, ckpt: str = "",
           n_points: int = 2048, seed: int = 0, normalize: str = "bbox", device: str = "cpu",
           workers: int | None = None, timeout: float | None = 60.0,
           overwrite: bool = False, progress: bool = True, batch_size: int = 32,
           protocol: str = "release", decode: str = "fit", fit_options=None,
           index=None, code: bool = True) -> list[Input]:
    """Run every input file through ``model`` (a PointCloudEncoderModule); write the outputs
    (module doc). A bad file is recorded (status ``bad``) and the others go on."""
    frame = getattr(model, "cloud_frame", DATASET)
    if normalize == "bbox" and frame == DATASET:
        log.warning("%s was trained on clouds in the dataset frame (it records no points.frame"
                    "): a scan is centred on its box, which that encoder never saw, so its "
                    "solids are often invalid or off; retrain it with task=train_pc2cad "
                    "(points.frame=bbox, the default)", ckpt or "the encoder")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    items = [Input(p, name) for p, name in zip(inputs, output_names(inputs))]
    todo: list[Input] = []
    with progress_bar("read", len(items), enabled=progress) as update:
        for it in items:
            if not overwrite and _written_by(out / f"{it.name}.h5", decode):
                it.status = "skipped"
            else:
                try:
                    prepare_input(it, n_points, seed, normalize)
                    if getattr(model, "use_normals", False) and it.normals is None:
                        raise PointCloudInputError(
                            it.path, "this encoder reads normals and the file has none "
                                     "(a mesh, or (N, 6) points and normals)")
                    todo.append(it)
                except PointCloudInputError as e:
                    it.status, it.reason = "bad", e.reason
                    log.warning("skipping %s: %s", it.path, e.reason)
            update(advance=1)
    # a fit check draws its own bar (the candidates built), one at a time
    encode(model, todo, device=device, batch_size=batch_size, decode=decode,
           fit_options=fit_options, index=index, progress=progress)
    payloads = {}
    for it in todo:
        it.outputs = {k: str(out / f"{it.name}.{k}")
                      for k in ("h5", "step", "png") + (("py",) if code else ())}
        payloads[it.name] = {"vec": it.vec, "name": it.name, "points": it.points,
                             "center": it.frame.center, "scale": it.frame.scale,
                             "place": normalize == "bbox",
                             "step": it.outputs["step"], "png": it.outputs["png"],
                             "py": it.outputs.get("py"), "protocol": protocol}
    results = build_all(payloads, workers, timeout, progress)
    for it in todo:
        r = results[it.name]
        valid = r.valid
        it.boxes = r.points if valid else None
        it.status, it.reason = ("done", "") if valid else ("invalid", r.reason or "failed")
        if valid and "py" in it.outputs and not Path(it.outputs["py"]).is_file():
            del it.outputs["py"]                              # its script could not be written
        if not valid:
            for k in ("step", "py"):                          # an older run's
                if k in it.outputs:
                    Path(it.outputs.pop(k)).unlink(missing_ok=True)
            _failure_png(it, it.reason, Path(it.outputs["png"]))
            log.warning("%s: no solid (%s)", it.path, it.reason)
        write_vector_file(Path(it.outputs["h5"]), it, ckpt, valid, it.reason, frame,
                          normalize, decode)
    return items


def report(items: list[Input], seconds: float) -> dict[str, Any]:
    counts = {s: sum(it.status == s for it in items)
              for s in ("done", "invalid", "bad", "skipped")}
    return {"inputs": len(items), **counts, "seconds": seconds,
            "seconds_per_file": seconds / max(1, len(items) - counts["skipped"]),
            "files": [{"input": str(it.path), "status": it.status, "reason": it.reason,
                       **it.outputs, **({"placed_box": it.boxes[2:].tolist()}
                                        if it.boxes is not None else {}),
                       **(_fit_record(it.fit) if it.fit is not None else {})}
                      for it in items]}


def _fit_record(choice) -> dict[str, Any]:
    """What report.json says of a fit-checked decode: the fit, the winner, the counts."""
    return {"fit_cd": choice.fit_cd, "fit_source": choice.source,
            "fit_candidates": choice.made, "fit_built": choice.built}


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("input"):
        raise ValueError("task=pc2cad needs input=FILE or input=FOLDER "
                         f"(point clouds {', '.join(FORMATS)})")
    if not cfg.get("ckpt"):
        raise ValueError("task=pc2cad needs ckpt=PATH (a checkpoint of task=train_pc2cad)")
    from deepcad_lit.cad.errors import UsageError
    from deepcad_lit.cad.sequence import GENERATION_PROTOCOLS
    if str(cfg.get("protocol") or "release") not in GENERATION_PROTOCOLS:
        raise UsageError(f"protocol={cfg.protocol!r} is not a protocol of task=pc2cad",
                         "protocol=release (the release's rules, the default) or "
                         "protocol=strict")
    from deepcad_lit.lit.fit import PC2CAD_DECODES, FitOptions
    decode = str(cfg.get("decode") or "fit")
    if decode not in PC2CAD_DECODES:
        raise UsageError(f"decode={decode!r} is not a decode of task=pc2cad",
                         "decode=fit (candidates checked against the input, the default), "
                         "decode=rules (the most probable vector the release's command rules "
                         "accept) or decode=argmax (the paper's)")
    fit_options = None
    if decode == "fit":
        try:
            fit_options = FitOptions.from_config(
                cfg.get("fit"), protocol=str(cfg.get("protocol") or "release"),
                workers=cfg.get("workers"))
        except (TypeError, ValueError) as e:
            raise UsageError(f"fit options: {e}", "see conf/task/pc2cad.yaml's fit group")
    if cfg.get("workers") != 0:
        from deepcad_lit.cad.workers import warm_up
        warm_up()                  # the workers' kernel imports while torch imports here
    inputs = list_inputs(cfg.input)
    single = not Path(cfg.input).is_dir()
    if single:                     # one file: a bad one is the job's one clear error
        read_point_cloud(inputs[0], n_points=int(cfg.n_points), seed=int(cfg.seed))
    out = Path(cfg.get("out") or cfg.paths.output_dir)
    device = cfg.get("device") or "cpu"
    model = load_model(cfg.ckpt, cfg.get("ae_ckpt"), device)
    index = None
    if decode == "fit" and "retrieval" in fit_options.sources and fit_options.retrieval:
        from deepcad_lit.data.retrieval import index_path
        from deepcad_lit.lit.fit import load_index
        index = load_index(cfg.get("index") or index_path(cfg.ckpt), model.hparams["ae_sha256"])
    t0 = time.perf_counter()
    items = pc2cad(model, inputs, out, ckpt=str(cfg.ckpt), n_points=int(cfg.n_points),
                   seed=int(cfg.seed), normalize=str(cfg.normalize), device=device,
                   workers=cfg.get("workers"), timeout=cfg.get("timeout"),
                   overwrite=bool(cfg.get("overwrite", False)),
                   progress=bool(cfg.get("progress", True)),
                   batch_size=int(cfg.get("batch_size", 32)),
                   protocol=str(cfg.get("protocol") or "release"), decode=decode,
                   fit_options=fit_options, index=index, code=bool(cfg.get("code", True)))
    summary = {**report(items, time.perf_counter() - t0), "frame": model.cloud_frame,
               "normalize": str(cfg.normalize), "decode": decode}
    write_text(out / REPORT_NAME, json.dumps(summary, indent=1))
    if single and items[0].status == "bad":
        raise PointCloudInputError(items[0].path, items[0].reason)
    log.info("%d inputs: %d done, %d without a solid, %d bad, %d skipped (%.2fs a file) -> %s",
             summary["inputs"], summary["done"], summary["invalid"], summary["bad"],
             summary["skipped"], summary["seconds_per_file"], out)
    return summary


__all__ = ["run", "pc2cad", "load_model", "list_inputs", "output_names", "build_export_job",
           "Input", "REPORT_NAME"]
