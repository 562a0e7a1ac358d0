"""``task=to_code``: models as editable build123d scripts (:mod:`deepcad_lit.cad.code`).

    python -m deepcad_lit task=to_code input=FILE_OR_DIR out=DIR [scale=S] [normalize=true]

``input``:

- one file: a DeepCAD (or Fusion 360) JSON, written in its own units (``normalize=true``: in
  the normalised frame), or an ``.h5`` vector file (dataset ``vec`` or ``out_vec``; normalised
  units, times ``scale``) -> ``out/NAME.py``; a file that makes no solid is the job's error;
- a converted data folder (``task=convert``'s ``out``, or the release's ``data`` folder: it
  holds ``cad_vec/``) -> ``out/XXXX/ID.py`` for every id, and ``out/code.jsonl``: one line
  ``{"id", "split", "code"}`` per script, the ids of ``split_file`` (default
  ``input/train_val_test_split.json``) in its order, train then validation then test, then
  the ids it does not list (sorted, ``split`` null) -- the DeepCAD data as code;
- any other folder: every ``.json`` and ``.h5`` file under it -> ``out/<its path>.py``.

In a batch a file that does not read, does not decode or makes no solid is skipped with one
line naming it and the reason, and listed in ``out/report.json``; the others go on. The solids
are built in the fault-isolated workers (:mod:`deepcad_lit.cad.workers`: a model that hangs or
crashes the kernel fails alone). Every file is written atomically; a rerun skips the models
whose script exists (``overwrite=true`` writes them all again) and tries the failed ones again.

``protocol``: null reads a vector's rows as they are; ``release`` / ``strict`` read it as a
generated (decoded) vector is read by ``task=generate`` (sketch rows after the last extrusion
dropped, or not).
"""

from __future__ import annotations

import json
import logging
import os
import statistics
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from deepcad_lit.cad.atomic import TMP_PREFIX, atomic_path, write_text
from deepcad_lit.cad.errors import CADError, UsageError
from deepcad_lit.progress import progress_bar

log = logging.getLogger(__name__)

REPORT_NAME, JSONL_NAME = "report.json", "code.jsonl"
SUFFIXES = (".json", ".h5")
VEC_DIR, SPLIT_NAME = "cad_vec", "train_val_test_split.json"
SPLITS = ("train", "validation", "test")


def is_data_folder(path: Path) -> bool:
    """A converted data folder: one that holds ``cad_vec/``."""
    return path.is_dir() and (path / VEC_DIR).is_dir()


def find_models(input_: Path, out: Path) -> list[tuple[str, Path, Path]]:
    """(name, source file, script path) of every model of ``input_`` (module doc)."""
    if input_.is_file():
        return [(input_.stem, input_, out / f"{input_.stem}.py")]
    if is_data_folder(input_):
        root = input_ / VEC_DIR
        files = sorted(p for p in root.glob("*/*.h5") if not p.name.startswith(TMP_PREFIX))
        return [(f"{p.parent.name}/{p.stem}", p, out / p.parent.name / f"{p.stem}.py")
                for p in files]
    files = sorted(p for p in input_.rglob("*") if p.is_file() and p.suffix in SUFFIXES
                   and not any(part.startswith(".") for part in p.relative_to(input_).parts))
    stems: dict[Path, int] = {}
    for p in files:
        key = p.relative_to(input_).with_suffix("")
        stems[key] = stems.get(key, 0) + 1
    out_list = []
    for p in files:
        rel = p.relative_to(input_).with_suffix("")
        if stems[rel] > 1:                     # a.json and a.h5 side by side
            rel = rel.with_name(f"{rel.name}_{p.suffix.lstrip('.')}")
        out_list.append((str(p.relative_to(input_)), p, out / rel.with_suffix(".py")))
    return out_list


def read_split_order(path: Path | None) -> dict[str, str]:
    """id -> split of a ``train_val_test_split.json``, in its order (train, validation,
    test); {} for None."""
    if path is None:
        return {}
    try:
        data = json.loads(Path(path).read_text())
        order = {}
        for split in SPLITS:
            for mid in data.get(split, []):
                order.setdefault(str(mid), split)
        return order
    except (OSError, ValueError, AttributeError) as e:
        raise UsageError(f"split_file={path} cannot be read as a split ({e})",
                         "split_file=PATH of a train_val_test_split.json, or null") from e


def write_jsonl(out: Path, models: list[tuple[str, Path, Path]], split: dict[str, str]) -> dict:
    """``out/code.jsonl`` of the scripts that exist, in the split's order (module doc)."""
    scripts = {name: script for name, _, script in models if script.is_file()}
    ordered = [mid for mid in split if mid in scripts]
    rest = sorted(set(scripts) - set(ordered))
    counts = {s: 0 for s in SPLITS} | {"none": 0}
    with atomic_path(out / JSONL_NAME) as tmp, open(tmp, "w", encoding="utf-8") as f:
        for mid in ordered + rest:
            s = split.get(mid)
            counts[s or "none"] += 1
            f.write(json.dumps({"id": mid, "split": s,
                                "code": scripts[mid].read_text(encoding="utf-8")}) + "\n")
    return {"path": str(out / JSONL_NAME), "lines": len(ordered) + len(rest), **counts}


def to_code(input_: str | os.PathLike, out: str | os.PathLike, *, scale: float | None = None,
            normalize: bool = False, protocol: str | None = None, flavour: str = "build123d",
            split_file: str | os.PathLike | None = None, workers: int | None = None,
            timeout: float | None = 60.0, overwrite: bool = False,
            progress: bool = True) -> dict[str, Any]:
    """Write the scripts (module doc); returns the report (also ``out/report.json``)."""
    from deepcad_lit.cad.code import FLAVOURS, write_script_job
    from deepcad_lit.cad.workers import default_workers, run_jobs

    input_, out = Path(input_), Path(out)
    if not input_.exists():
        raise UsageError(f"input {input_} does not exist",
                         "input=FILE (.json, .h5) or input=DIR (a folder of them, or a "
                         "converted data folder)")
    if input_.is_file() and input_.suffix not in SUFFIXES:
        raise UsageError(f"input {input_} is not a .json or .h5 file",
                         "input=FILE.json, FILE.h5 or a folder")
    if flavour not in FLAVOURS:
        raise UsageError(f"flavour={flavour!r} is not a flavour of task=to_code",
                         f"flavour={FLAVOURS[0]} (CadQuery does not install beside the "
                         "pinned OCP: README)")
    if protocol not in (None, "release", "strict"):
        raise UsageError(f"protocol={protocol!r} is not a way to read a vector",
                         "protocol=null (its rows as they are), release or strict")
    models = find_models(input_, out)
    data_folder = is_data_folder(input_)
    out.mkdir(parents=True, exist_ok=True)
    for tmp in out.rglob(f"{TMP_PREFIX}*"):         # what a killed run was writing
        tmp.unlink(missing_ok=True)
    todo = [m for m in models if overwrite or not m[2].is_file()]
    payloads = [{"source": str(src), "name": str(src) if not data_folder else name,
                 "stem": script.stem, "out": str(script), "scale": scale,
                 "normalize": normalize, "protocol": protocol, "flavour": flavour}
                for name, src, script in todo]
    failures: dict[str, str] = {}
    seconds: list[float] = []
    t0 = time.perf_counter()
    with progress_bar("scripts", len(todo), enabled=progress and bool(todo),
                      counters={"failed": 0}) as update:

        def done(index: int, result) -> None:
            name, src, _ = todo[index]
            if result.valid:
                seconds.append(result.seconds)
            else:
                failures[name] = result.reason or "failed"
                log.warning("skipping %s: %s", src, failures[name])
            update(advance=1, failed=len(failures))

        run_jobs(payloads, write_script_job, 0, 0,
                 default_workers() if workers is None else int(workers), timeout, done)
    wall = time.perf_counter() - t0
    report: dict[str, Any] = {
        "input": str(input_), "out": str(out), "models": len(models),
        "written": len(seconds), "already_there": len(models) - len(todo),
        "failed": len(failures), "failures": dict(sorted(failures.items())),
        "seconds": wall, "seconds_per_model_median": (statistics.median(seconds)
                                                      if seconds else None),
        "worker_seconds": sum(seconds), "scale": scale, "normalize": normalize,
        "protocol": protocol, "flavour": flavour}
    if data_folder:
        split_path = Path(split_file) if split_file else input_ / SPLIT_NAME
        split = read_split_order(split_path if split_path.is_file() or split_file else None)
        report["split_file"] = str(split_path) if split else None
        report["jsonl"] = write_jsonl(out, models, split)
    write_text(out / REPORT_NAME, json.dumps(report, indent=1))
    return report


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("input"):
        raise UsageError("task=to_code needs input=FILE_OR_DIR",
                         "input=model.json, input=vec.h5 or input=DIR")
    input_ = Path(str(cfg.input))
    out = Path(str(cfg.get("out") or cfg.paths.output_dir))
    if cfg.get("workers") != 0:
        from deepcad_lit.cad.workers import warm_up
        warm_up()
    report = to_code(input_, out, scale=cfg.get("scale"), normalize=bool(cfg.get("normalize")),
                     protocol=cfg.get("protocol"), flavour=str(cfg.get("flavour") or
                                                               "build123d"),
                     split_file=cfg.get("split_file"), workers=cfg.get("workers"),
                     timeout=cfg.get("timeout"), overwrite=bool(cfg.get("overwrite")),
                     progress=bool(cfg.get("progress", True)))
    if input_.is_file() and report["failed"]:
        raise CADError(next(iter(report["failures"].values())), str(input_))
    median = report["seconds_per_model_median"]
    log.info("%d of %d models as scripts in %s (%d already there, %d failed; %.1fs, median "
             "%s a model)%s", report["written"] + report["already_there"], report["models"],
             out, report["already_there"], report["failed"], report["seconds"],
             f"{median * 1e3:.0f} ms" if median is not None else "-",
             f"; {report['jsonl']['lines']} lines in {report['jsonl']['path']}"
             if report.get("jsonl") else "")
    return report


__all__ = ["run", "to_code", "find_models", "write_jsonl", "is_data_folder"]
