"""The batch converter on the real DeepCAD JSON of ../shared/data (folder 0001).

One full conversion (session fixture) is shared by the tests here; the kill-and-resume test
uses a subset through the real CLI (``python -m deepcad_lit task=convert``).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import h5py
import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, load_json, macro as M, read_vec
from deepcad_lit.data.convert import (JOURNAL_NAME, REPORT_NAME, TMP_PREFIX, convert_tree,
                                      find_json, model_id, reason_group, vec_path)
from deepcad_lit.data.store import PACKED_NAME, open_store

ROOT = Path(__file__).resolve().parents[1]


def _core(path: str) -> tuple[np.ndarray | None, str | None]:
    """The CAD core's own conversion of one file: (vector, None) or (None, reason)."""
    try:
        return load_json(path).to_vector("release"), None
    except CADFormatError as e:
        return None, e.reason


@pytest.fixture(scope="session")
def converted(deepcad_json_dir, tmp_path_factory):
    """(out, report) of the full conversion of cad_json/0001, 2 processes."""
    out = tmp_path_factory.mktemp("convert") / "shared0001"
    report = convert_tree(deepcad_json_dir, out, workers=2, progress=False)
    return out, report


@pytest.fixture(scope="session")
def core_results(deepcad_json_dir):
    """{id: (vector | None, reason | None)} from load_json(...).to_vector() directly."""
    items = find_json(deepcad_json_dir)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(_core, [str(p) for _, p in items], chunksize=32))
    return {mid: r for (mid, _), r in zip(items, results)}


def test_ids_follow_the_split_spelling(deepcad_json_dir, split_file):
    items = find_json(deepcad_json_dir)
    assert [mid for mid, _ in items] == sorted(mid for mid, _ in items)
    assert all(re.fullmatch(r"\d{4}/\d{8}", mid) for mid, _ in items)
    split = json.loads(split_file.read_text())
    listed = set(split["train"]) | set(split["validation"]) | set(split["test"])
    assert sum(mid in listed for mid, _ in items) > len(items) // 2
    # Flat and nested layouts give the same id.
    path = items[0][1]
    assert model_id(path, path.parent) == model_id(path, path.parent.parent) == items[0][0]


def test_report_agrees_with_the_cad_core(converted, core_results):
    out, report = converted
    assert json.loads((out / REPORT_NAME).read_text()) == report
    core_ok = {mid for mid, (vec, _) in core_results.items() if vec is not None}
    core_reasons = {mid: r for mid, (vec, r) in core_results.items() if vec is None}
    assert report["total"] == len(core_results)
    assert report["converted"] == len(core_ok)
    assert report["skipped"] == len(core_reasons) > 0
    assert report["errors"] == 0 and report["error_reasons"] == {}
    assert report["reasons"] == core_reasons
    # Every skipped id sits under its reason's group, each group sorted, counts add up.
    listed = []
    for group, entry in report["skipped_by_reason"].items():
        assert entry["count"] == len(entry["ids"]) and entry["ids"] == sorted(entry["ids"])
        assert all(reason_group(core_reasons[mid]) == group for mid in entry["ids"])
        listed += entry["ids"]
    assert sorted(listed) == sorted(core_reasons)
    # Similar reasons are grouped: all the "N rows in a loop > 15" under one group.
    in_loop = {mid for mid, r in core_reasons.items() if "rows in a loop" in r}
    assert in_loop and set(report["skipped_by_reason"]["over the limits: rows in a loop"]["ids"]) == in_loop
    # The tree holds exactly the converted ids, each the CAD core's vector.
    tree = open_store(out)
    assert set(tree.ids) == core_ok
    for mid in core_ok:
        assert np.array_equal(read_vec(vec_path(out, mid)), core_results[mid][0]), mid


def test_packed_store_reads_back_every_vector(converted):
    out, report = converted
    packed, tree = open_store(out / PACKED_NAME), open_store(out)
    assert packed.ids == tree.ids and len(packed) == report["converted"]
    with h5py.File(out / PACKED_NAME, "r") as f:
        assert f["vecs"].dtype == np.int16 and f["vecs"].shape == (len(packed), M.MAX_TOTAL_LEN, M.N_COLS)
        assert f["ids"].dtype.kind == "S"
        lengths = f["lengths"][()]
        assert f.attrs["encoding"] == "release"
    for mid, n in zip(packed.ids, lengths):
        vec = tree.get(mid)
        got = packed.get(mid)
        assert got.dtype == np.int64 and len(vec) == n
        assert np.array_equal(got, vec), mid


def test_rerun_skips_what_is_done(converted, deepcad_json_dir):
    out, report = converted
    before = {p: p.stat().st_mtime_ns for p in (out / "cad_vec").rglob("*.h5")}
    packed_mtime = (out / PACKED_NAME).stat().st_mtime_ns
    again = convert_tree(deepcad_json_dir, out, workers=2, progress=False)
    assert again == report
    assert {p: p.stat().st_mtime_ns for p in (out / "cad_vec").rglob("*.h5")} == before
    assert (out / PACKED_NAME).stat().st_mtime_ns == packed_mtime
    journal = (out / JOURNAL_NAME).read_text().splitlines()
    assert len(journal) == 1 + report["total"]   # the header, then one line per id, once


def test_faithful_encoding_and_encoding_mismatch(deepcad_json_dir, tmp_path):
    items = find_json(deepcad_json_dir)[:40]
    source = tmp_path / "src"
    source.mkdir()
    for _, path in items:
        (source / path.name).symlink_to(path)
    out = tmp_path / "out"
    report = convert_tree(source, out, encoding="faithful", workers=1, pack=False, progress=False)
    assert report["encoding"] == "faithful" and not (out / PACKED_NAME).exists()
    for mid, path in items:
        try:
            expected = load_json(path).to_vector("faithful")
        except CADFormatError:
            assert mid in report["reasons"]
            continue
        assert np.array_equal(read_vec(vec_path(out, mid)), expected)
    with pytest.raises(ValueError, match="encoding=faithful"):
        convert_tree(source, out, encoding="release", workers=1, progress=False)


def test_reason_groups():
    assert reason_group("17 rows in a loop > 15") == "over the limits: rows in a loop"
    assert reason_group("12 extrusions > 10") == "over the limits: extrusions"
    assert reason_group("7 loops in a profile > 6") == "over the limits: loops in a profile"
    assert reason_group("70 rows > 60") == "over the limits: rows in all"
    assert reason_group("malformed JSON (missing key 'entities')") == "malformed JSON"
    assert reason_group("arc JGB with radius 0.0, sweep 3.1") == reason_group(
        "arc JHK with radius -1.5, sweep 0") == "arc with radius #, sweep #"
    assert reason_group("unsupported curve type 'BSpline3D'") == "unsupported curve type 'BSpline3D'"


def _cli(source: Path, out: Path, hydra_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "deepcad_lit", "task=convert", f"source={source}",
            f"out={out}", "progress=false", f"hydra.run.dir={hydra_dir}", *extra]


def _tree_bytes(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted((out / "cad_vec").rglob("*"))
            if p.is_file()}


def test_killed_run_resumes_to_identical_output(deepcad_json_dir, tmp_path):
    items = find_json(deepcad_json_dir)[:300]
    source = tmp_path / "src"
    source.mkdir()
    for _, path in items:
        (source / path.name).symlink_to(path)
    env = {**os.environ, "DEEPCAD_ROOT": str(ROOT)}

    # An uninterrupted run (in process) is the reference.
    ref = tmp_path / "ref"
    convert_tree(source, ref, workers=1, progress=False)

    # The real CLI, killed (SIGKILL, with its worker processes) once some ids are done.
    out = tmp_path / "out"
    journal = out / JOURNAL_NAME
    proc = subprocess.Popen(_cli(source, out, tmp_path / "hydra1", "workers=2"), env=env,
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if journal.exists() and journal.read_bytes().count(b"\n") > 40:
                break
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before the kill: {err.decode()[-2000:]}"
    done = journal.read_bytes().count(b"\n") - 1
    assert 0 < done < len(items), "the kill did not land midway"
    assert not (out / REPORT_NAME).exists()
    # No half vector file under a final name: every final file reads back.
    for path in (out / "cad_vec").rglob("*.h5"):
        if not path.name.startswith(TMP_PREFIX):
            read_vec(path)

    # The rerun finishes the job; the output is the uninterrupted run's, byte for byte.
    rerun = subprocess.run(_cli(source, out, tmp_path / "hydra2", "workers=2"), env=env,
                           capture_output=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr.decode()[-3000:]
    assert _tree_bytes(out) == _tree_bytes(ref)
    assert (out / REPORT_NAME).read_bytes() == (ref / REPORT_NAME).read_bytes()
    assert (out / PACKED_NAME).read_bytes() == (ref / PACKED_NAME).read_bytes()
    assert not [p for p in out.rglob(f"{TMP_PREFIX}*")]
    lines = journal.read_text().splitlines()
    assert len({json.loads(line)["id"] for line in lines[1:]}) == len(items)
