"""``task=render``: pictures of models, one PNG per input file and a captioned gallery.

    python -m deepcad_lit task=render input=FILE_OR_DIR [out=DIR] [size=256] [overwrite=true]

Inputs: ``.step``/``.stp`` files (drawn to their own size), DeepCAD ``.json`` files (built in
normalised units) and ``.h5`` vector files (dataset ``vec``, or ``out_vec`` of a result file),
each framed on its own bounding box (the whole shape, whatever its size and place, even
outside the normalised cube); a folder is searched recursively. Each
model is built and drawn in a fault-isolated worker (:func:`deepcad_lit.cad.render.render_many`):
a file that does not parse, a model the kernel rejects, hangs on or crashes on, fails alone,
with its reason in the log and as the caption of its grey tile in the gallery.

Writes (atomically) ``<out>/<name>.png`` per model (``name``: the file's path under the input
folder, "/" -> "_", without its suffix; with it where two inputs would share a name),
``<out>/gallery.png`` (the first ``gallery_max`` inputs, captioned with the file name or the
failure reason) and ``<out>/render.json`` (each input's PNG or reason). A rerun keeps the PNGs
already there (``overwrite=true`` redraws them) and retries the failures.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from deepcad_lit.cad.atomic import TMP_PREFIX, write_text
from deepcad_lit.cad.render import (RENDER_SUFFIXES, gallery, placeholder, render_many,
                                    save_png)

log = logging.getLogger(__name__)

GALLERY_NAME = "gallery.png"
REPORT_NAME = "render.json"


def find_inputs(path: Path) -> list[Path]:
    """The renderable files at ``path``: itself, or those under it (recursive, sorted, temp
    files left out). Raises FileNotFoundError for a missing path, ValueError for a file of
    another kind (``python -m deepcad_lit`` prints either as one ``error:`` line)."""
    if not path.exists():
        raise FileNotFoundError(f"input {path} does not exist (input=FILE or input=DIR of "
                                f"{', '.join(RENDER_SUFFIXES)} files)")
    if path.is_file():
        if path.suffix.lower() not in RENDER_SUFFIXES:
            raise ValueError(f"input {path} is not a {', '.join(RENDER_SUFFIXES)} file")
        return [path]
    return sorted(p for p in path.rglob("*") if p.is_file()
                  and p.suffix.lower() in RENDER_SUFFIXES and not p.name.startswith(TMP_PREFIX))


def png_names(files: list[Path], root: Path) -> list[str]:
    """One PNG name per input: its path under ``root`` with "/" -> "_", suffix dropped, or
    kept (as ``_json``, ``_step``...) where two inputs would otherwise share a name."""
    def base(p: Path, with_suffix: bool) -> str:
        rel = p.relative_to(root) if root in p.parents else Path(p.name)
        stem = "_".join(rel.parent.parts + (rel.stem,))
        return f"{stem}_{p.suffix[1:].lower()}" if with_suffix else stem
    plain = [base(p, False) for p in files]
    counts = {n: plain.count(n) for n in plain}
    return [base(p, True) if counts[n] > 1 else n for p, n in zip(files, plain)]


def _read_png(path: Path) -> np.ndarray | None:
    from PIL import Image
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except Exception as e:                 # a damaged PNG of an earlier run: draw it again
        log.warning("cannot read %s (%s); drawing it again", path, e)
        return None


def run(cfg: DictConfig) -> dict:
    source = Path(str(cfg.input))
    files = find_inputs(source)
    out = Path(str(cfg.out)) if cfg.get("out") else Path(cfg.paths.output_dir)
    size = int(cfg.size)
    root = source if source.is_dir() else source.parent
    names = png_names(files, root)
    pngs = [out / f"{n}.png" for n in names]
    if not files:
        log.warning("no .step, .stp, .h5 or .json files under %s", source)

    images: list[np.ndarray | None] = [None] * len(files)
    reasons: list[str | None] = [None] * len(files)
    todo = []
    for i, png in enumerate(pngs):
        if png.exists() and not cfg.get("overwrite", False):
            images[i] = _read_png(png)
        if images[i] is None:
            todo.append(i)
    if len(files) > len(todo):
        log.info("%d of %d pictures already in %s (overwrite=true draws them again)",
                 len(files) - len(todo), len(files), out)

    results = render_many([str(files[i]) for i in todo], size=size, workers=cfg.workers,
                          timeout=cfg.timeout, progress=bool(cfg.get("progress", True)))
    for i, (image, reason) in zip(todo, results):
        if image is None:
            reasons[i] = reason
            log.warning("cannot render %s: %s", files[i], reason)
        else:
            images[i] = image
            save_png(image, pngs[i])

    shown = range(min(len(files), int(cfg.get("gallery_max", 100))))
    tiles = [images[i] if images[i] is not None else placeholder(reasons[i] or "failed", size)
             for i in shown]
    captions = [files[i].name if images[i] is not None else f"{files[i].name}: {reasons[i]}"
                for i in shown]
    title = (f"{source.name or source}: {sum(im is not None for im in images)} of {len(files)} "
             "drawn, each to fit its tile")
    gallery_png = save_png(gallery(tiles, captions, title=title), out / GALLERY_NAME)

    report = {
        "input": str(source), "out": str(out), "size": size, "total": len(files),
        "rendered": sum(im is not None for im in images),
        "failed": sum(r is not None for r in reasons),
        "gallery": str(gallery_png),
        "models": [{"file": str(f), "png": str(p) if im is not None else None, "reason": r}
                   for f, p, im, r in zip(files, pngs, images, reasons)],
    }
    write_text(out / REPORT_NAME, json.dumps(report, indent=1) + "\n")
    log.info("%d of %d models drawn; %d failed", report["rendered"], len(files), report["failed"])
    log.info("pictures in %s; gallery: %s", out, gallery_png)
    return report
