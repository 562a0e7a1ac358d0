"""The batch converter: a tree of DeepCAD JSON -> a ``cad_vec`` tree, a report and a packed store.

Input: ``source/XXXX/ID.json`` (the release's layout) or flat ``source/ID.json`` (then the
folder ``XXXX`` is the id's first 4 characters, as in the release, where ``00010001`` lives in
``0001``), or one JSON file. Ids are ``"XXXX/ID"``, the spelling of
``train_val_test_split.json``. Each file is read by the reader its content asks for
(:func:`deepcad_lit.cad.fusion360.load_cad_json`): DeepCAD (Onshape) JSON, or Fusion 360
Gallery reconstruction JSON (``conf/data/fusion360.yaml`` converts those).

Output, in ``out/``:

- ``cad_vec/XXXX/ID.h5``: one (N, 17) int64 dataset ``vec`` per converted model
  (:func:`deepcad_lit.cad.write_vec`, atomic).
- ``report.json``: how many were converted, and every skipped id under its reason group
  (:func:`reason_group`, e.g. ``"over the limits: rows in a loop"``) with its full reason.
  It holds nothing that depends on timing or order, so a resumed run writes the same bytes.
- ``vectors.h5`` (``pack=True``): every converted vector padded to 60 rows as int16 in
  ``vecs`` (M, 60, 17), ``ids`` (M,) fixed-length byte strings, ``lengths`` (M,) int16 (rows
  before padding, the final EOS included); sorted by id (:func:`pack_tree`).
- ``ids.txt``: the converted ids, one a line, sorted (a split list: ``data.split_override``
  and ``data.ids`` read such files).
- ``journal.jsonl``: the per-id record that makes a rerun resume. Its first line names the
  encoding; then one line per finished id (``{"id", "status", "reason"}``), appended by the
  parent process only after the id's vector file is in place, in one ``write`` each. A run
  killed at any point leaves at worst a truncated last line, which the next run drops (and
  converts that id again, to the same bytes). Its line order follows completion order, so
  it is the one file that differs between runs.

Statuses: ``converted``; ``skipped`` (a :class:`CADFormatError`: the model is outside the
format, so a rerun does not try again); ``error`` (anything else: a bug, retried by a rerun,
listed under ``errors`` in the report). Runs on one ``out`` must not overlap: a lock file
(``out/.convert.lock``) makes a second one wait for the first.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import multiprocessing
import os
import re
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import h5py
import numpy as np

from deepcad_lit.cad import CADFormatError, macro as M, write_vec
from deepcad_lit.cad.atomic import atomic_path, write_text
from deepcad_lit.cad.fusion360 import load_cad_json
from deepcad_lit.cad.plane import check_encoding
from deepcad_lit.machine import unpin, usable_cores
from deepcad_lit.progress import progress_bar

from .store import PACKED_NAME, TMP_PREFIX, VEC_DIR, TreeStore   # TMP_PREFIX: write_vec's too

log = logging.getLogger(__name__)

REPORT_NAME = "report.json"
IDS_NAME = "ids.txt"
JOURNAL_NAME = "journal.jsonl"
LOCK_NAME = ".convert.lock"
PACK_DTYPE = np.int16           # levels are -1..255; int8 would not hold them

CONVERTED, SKIPPED, ERROR = "converted", "skipped", "error"


# --- ids and paths ---------------------------------------------------------------------

def model_id(json_path: Path, source: Path) -> str:
    """``"XXXX/ID"`` of ``json_path``: its folder under ``source``, or ``ID[:4]`` if flat."""
    stem = json_path.stem
    parent = json_path.parent
    folder = stem[:4] if parent == source else parent.name
    return f"{folder}/{stem}"


def find_json(source: str | os.PathLike) -> list[tuple[str, Path]]:
    """Every ``(id, path)`` under ``source`` (``XXXX/ID.json`` or ``ID.json``), sorted by id;
    a ``.json`` file as ``source`` is that one file (its id as if its folder were flat)."""
    source = Path(source)
    if source.is_file() and source.suffix == ".json":
        return [(model_id(source, source.parent), source)]
    if not source.is_dir():
        what = "is not a folder or a .json file" if source.exists() else "does not exist"
        raise FileNotFoundError(f"source {source} {what}")
    found: dict[str, Path] = {}
    paths = [*source.glob("*.json"), *source.glob("*/*.json")]
    for path in paths:
        if path.name.startswith("."):
            continue
        mid = model_id(path, source)
        if mid in found:
            raise ValueError(f"two files for id {mid}: {found[mid]} and {path}")
        found[mid] = path
    return sorted(found.items())


def vec_path(out: str | os.PathLike, mid: str) -> Path:
    """Where the vector of id ``"XXXX/ID"`` lives under ``out`` (``out/cad_vec/XXXX/ID.h5``)."""
    return Path(out) / VEC_DIR / f"{mid}.h5"


# --- reasons ---------------------------------------------------------------------------

# "17 rows in a loop > 15", "12 extrusions > 10", "70 rows > 60" (sequence.to_vector's words).
_OVER_LIMIT = re.compile(r"^\d+ (?P<what>.+?) > \d+$")
_CURVE_NAME = re.compile(r"^(?P<kind>arc|circle) \S+ ")
_PARENTHESIS = re.compile(r"\s*\(.*\)")
NON_FINITE = "non-finite number"        # how json_io.check_finite_numbers' reasons start
_NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(\.\d*)?([eE][-+]?\d+)?(?!\w)")


def reason_group(reason: str) -> str:
    """The group of a skip reason for the report: the reason without its particulars.

    ``"17 rows in a loop > 15"`` -> ``"over the limits: rows in a loop"``; ``"70 rows > 60"``
    -> ``"over the limits: rows in all"``; ``"non-finite number NaN in Sketch ..., field ..."``
    -> ``"non-finite number"`` (the full reason names the entity and the field); elsewhere
    parenthesised details are dropped, a curve's entity id is dropped and numbers become
    ``#`` (``"malformed JSON (missing key 'x')"`` -> ``"malformed JSON"``).
    """
    if reason.startswith(NON_FINITE):
        return NON_FINITE
    m = _OVER_LIMIT.match(reason)
    if m:
        what = m["what"]
        return f"over the limits: {'rows in all' if what == 'rows' else what}"
    group = _CURVE_NAME.sub(lambda c: f"{c['kind']} ", reason)
    group = _PARENTHESIS.sub("", group)
    return _NUMBER.sub("#", group).strip()


# --- one model -------------------------------------------------------------------------

def convert_one(json_path: str | os.PathLike, out_path: str | os.PathLike,
                encoding: str = "release") -> tuple[str, str | None]:
    """Convert one JSON file (DeepCAD or Fusion 360) into the vector file ``out_path``:
    ``(status, reason)``."""
    try:
        vec = load_cad_json(json_path).to_vector(encoding)
    except CADFormatError as e:
        return SKIPPED, e.reason
    except Exception as e:  # noqa: BLE001 -- a bug must not stop the batch; it is reported
        return ERROR, f"{type(e).__name__}: {e}"
    write_vec(out_path, vec)
    return CONVERTED, None


def _work(task: tuple[str, str, str, str]) -> tuple[str, str, str | None]:
    mid, json_path, out_path, encoding = task
    status, reason = convert_one(json_path, out_path, encoding)
    return mid, status, reason


# --- the journal -----------------------------------------------------------------------

class Journal:
    """``out/journal.jsonl``: the encoding, then one line per finished id (see module doc)."""

    def __init__(self, path: Path, encoding: str):
        self.path = path
        self.records: dict[str, tuple[str, str | None]] = {}
        self._load(encoding)
        self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if os.fstat(self._fd).st_size == 0:
            self._append({"encoding": encoding})

    def _load(self, encoding: str) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):     # a run killed mid-line: drop the partial line
            os.truncate(self.path, end)
            data = data[:end]
        lines = data.decode("utf-8").splitlines()
        if not lines:
            return
        head = json.loads(lines[0])
        if head.get("encoding") != encoding:
            raise ValueError(
                f"{self.path.parent} was converted with encoding={head.get('encoding')}, "
                f"not {encoding}: use another out folder or remove this one")
        for line in lines[1:]:
            rec = json.loads(line)
            self.records[rec["id"]] = (rec["status"], rec.get("reason"))

    def _append(self, record: dict) -> None:
        # One write() of a short line on an O_APPEND descriptor: a kill leaves it whole or
        # absent (or, at worst, truncated, which _load repairs).
        os.write(self._fd, (json.dumps(record, sort_keys=True) + "\n").encode("utf-8"))

    def add(self, mid: str, status: str, reason: str | None) -> None:
        self._append({"id": mid, "status": status, "reason": reason})
        self.records[mid] = (status, reason)

    def close(self) -> None:
        os.fsync(self._fd)
        os.close(self._fd)


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold ``out/.convert.lock``: a second run on ``out`` waits for the first, then resumes
    (finding its work done). The lock dies with its process, so a killed run frees it."""
    with open(out / LOCK_NAME, "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("waiting for another conversion into %s", out)
            fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def _remove_temporaries(out: Path) -> None:
    """Temporary files a killed run left behind (never a half final file: those are renamed)."""
    folders = [out]
    if (out / VEC_DIR).is_dir():
        folders += [out / VEC_DIR] + [p for p in (out / VEC_DIR).iterdir() if p.is_dir()]
    for folder in folders:
        with os.scandir(folder) as it:
            for entry in it:
                if entry.name.startswith(TMP_PREFIX) and entry.is_file():
                    os.unlink(entry.path)


# --- atomic writes ---------------------------------------------------------------------

def atomic_write(path: str | os.PathLike, write: Callable[[str], None], suffix: str = "") -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``."""
    with atomic_path(path, prefix=TMP_PREFIX) as tmp:
        write(tmp)


def _write_json(path: Path, obj: dict) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=1, sort_keys=False)
            f.write("\n")
    atomic_write(path, write, ".json")


# --- the report ------------------------------------------------------------------------

def build_report(records: dict[str, tuple[str, str | None]], ids: Sequence[str],
                 source: Path, encoding: str) -> dict:
    """The report of the ids ``ids`` from their journal records (deterministic: sorted)."""
    reasons: dict[str, str] = {}
    errors: dict[str, str] = {}
    groups: dict[str, list[str]] = {}
    converted = 0
    for mid in sorted(ids):
        status, reason = records[mid]
        if status == CONVERTED:
            converted += 1
        elif status == SKIPPED:
            reasons[mid] = reason or ""
            groups.setdefault(reason_group(reason or ""), []).append(mid)
        else:
            errors[mid] = reason or ""
    by_reason = {g: {"count": len(v), "ids": v}
                 for g, v in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0]))}
    return {
        "source": str(source),
        "encoding": encoding,
        "total": len(ids),
        "converted": converted,
        "skipped": len(reasons),
        "errors": len(errors),
        "skipped_by_reason": by_reason,
        "reasons": reasons,
        "error_reasons": errors,
    }


# --- packing ---------------------------------------------------------------------------

def pack_vectors(dest: str | os.PathLike, ids: Sequence[str], vectors: Sequence[np.ndarray],
                 attrs: dict | None = None, compression: str | None = None) -> Path:
    """Write the packed store ``dest`` (see module doc) from vectors in the order given;
    ``compression``: h5py's, of the vectors (e.g. "gzip": padded int16 rows shrink ~10x)."""
    dest = Path(dest)
    m = len(ids)
    vecs = np.empty((m, M.MAX_TOTAL_LEN, M.N_COLS), dtype=PACK_DTYPE)
    lengths = np.empty(m, dtype=np.int16)
    for i, vec in enumerate(vectors):
        vecs[i] = M.pad_vector(np.asarray(vec)).astype(PACK_DTYPE)
        lengths[i] = len(vec)
    width = max((len(s.encode()) for s in ids), default=1)
    id_bytes = np.array([s.encode() for s in ids], dtype=f"S{width}")

    def write(tmp: str) -> None:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("vecs", data=vecs, compression=compression)
            f.create_dataset("ids", data=id_bytes)
            f.create_dataset("lengths", data=lengths)
            for k, v in (attrs or {}).items():
                f.attrs[k] = v
    atomic_write(dest, write, ".h5")
    return dest


def pack_tree(root: str | os.PathLike, dest: str | os.PathLike | None = None,
              ids: Sequence[str] | None = None, attrs: dict | None = None) -> Path:
    """Pack the vectors of ``root/cad_vec`` (all, or ``ids``) into ``dest`` (default
    ``root/vectors.h5``), sorted by id. A file that cannot be read is a CADFormatError."""
    tree = TreeStore(root)
    ids = sorted(tree.ids if ids is None else ids)
    dest = Path(root) / PACKED_NAME if dest is None else Path(dest)
    return pack_vectors(dest, ids, (tree.get(mid) for mid in ids), attrs)


def _packed_ids(path: Path) -> list[str] | None:
    try:
        with h5py.File(path, "r") as f:
            return [b.decode() for b in f["ids"][()]]
    except (OSError, KeyError):
        return None


# --- the whole tree --------------------------------------------------------------------

def default_workers() -> int:
    """All the cores this process may use (those it had before a training pinned its torch
    threads to the free ones: :func:`deepcad_lit.machine.usable_cores`)."""
    return usable_cores()


def convert_tree(source: str | os.PathLike, out: str | os.PathLike, encoding: str = "release",
                 workers: int | None = None, pack: bool = True, progress: bool = True) -> dict:
    """Convert every JSON under ``source`` into ``out`` (module doc); resumes what is done.

    ``workers``: processes (None or 0: all cores; 1: in this process). Returns the report
    (also written to ``out/report.json``).
    """
    check_encoding(encoding)
    source, out = Path(source).resolve(), Path(out)
    items = find_json(source)
    if not items:
        raise FileNotFoundError(f"no .json files in {source} (nor in its subfolders)")
    out.mkdir(parents=True, exist_ok=True)
    with _locked(out):
        _remove_temporaries(out)
        journal = Journal(out / JOURNAL_NAME, encoding)
        try:
            todo = [(mid, path) for mid, path in items if not _is_done(journal, out, mid)]
            log.info("convert %s -> %s: %d models, %d done before, %d to do",
                     source, out, len(items), len(items) - len(todo), len(todo))
            _run(todo, out, encoding, workers or default_workers(), journal, progress)
        finally:
            journal.close()
        ids = [mid for mid, _ in items]
        report = build_report(journal.records, ids, source, encoding)
        converted_ids = [mid for mid in ids if journal.records[mid][0] == CONVERTED]
        # before report.json, which says the conversion finished
        write_text(out / IDS_NAME, "".join(f"{mid}\n" for mid in converted_ids))
        _write_json(out / REPORT_NAME, report)
        if pack:
            dest = out / PACKED_NAME
            if _packed_ids(dest) != converted_ids:
                pack_tree(out, dest, converted_ids, {"encoding": encoding})
    log.info("converted %d of %d (%d skipped, %d errors)", report["converted"], report["total"],
             report["skipped"], report["errors"])
    return report


def _is_done(journal: Journal, out: Path, mid: str) -> bool:
    status, _ = journal.records.get(mid, (None, None))
    if status == CONVERTED:
        return vec_path(out, mid).exists()
    return status == SKIPPED


def _run(todo: list[tuple[str, Path]], out: Path, encoding: str, workers: int,
         journal: Journal, progress: bool) -> None:
    tasks = [(mid, str(path), str(vec_path(out, mid)), encoding) for mid, path in todo]
    if not tasks:
        return
    with contextlib.ExitStack() as stack:
        update = stack.enter_context(progress_bar("convert", len(tasks), enabled=progress))
        if workers <= 1:
            results = map(_work, tasks)
        else:
            # spawn, not fork: the caller may be a training process with torch threads.
            ctx = multiprocessing.get_context("spawn")
            # unpin: every core, where the caller's torch threads avoid a busy one
            pool = stack.enter_context(ctx.Pool(min(workers, len(tasks)), initializer=unpin))
            results = pool.imap_unordered(_work, tasks, chunksize=8)
        for mid, status, reason in results:
            journal.add(mid, status, reason)
            update(advance=1)


def read_report(out: str | os.PathLike) -> dict:
    """``out/report.json`` of a finished conversion."""
    with open(Path(out) / REPORT_NAME, encoding="utf-8") as f:
        return json.load(f)


__all__ = [
    "convert_tree", "convert_one", "find_json", "model_id", "vec_path", "reason_group",
    "build_report", "pack_vectors", "pack_tree", "atomic_write", "read_report",
    "default_workers",
]
