"""task=to_code: files and folders to scripts; bad files one line each while the batch goes
on; a converted data folder to code.jsonl in its split's order; a killed batch resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.code_check import compare, measure, run_scripts
from deepcad_lit.cad.h5io import write_vec
from deepcad_lit.cad.solid import build_solid

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def procedural():
    """(JSON documents, their vectors) of a few procedural models whose vectors build."""
    from deepcad_lit.cad.json_io import parse_json
    from deepcad_lit.cad.errors import CADError
    from deepcad_lit.data import procedural as P

    docs, vecs = [], []
    i = 0
    while len(vecs) < 6:
        doc = P.generate_model(P.model_rng(11, i))
        i += 1
        vec = parse_json(doc).to_vector()
        try:
            build_solid(vec)
        except CADError:
            continue
        docs.append(doc)
        vecs.append(vec)
    return docs, vecs


def _cli(*args: str, timeout: int = 600, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, DEEPCAD_ROOT=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "deepcad_lit", "task=to_code", *args,
                           "progress=false"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    return proc


def test_bad_files_get_one_line_each_and_the_batch_goes_on(procedural, tmp_path):
    docs, vecs = procedural
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    (src / "good.json").write_text(json.dumps(docs[0]))
    write_vec(src / "sub" / "good.h5", vecs[1])
    (src / "broken.json").write_text('{"sequence": [')
    curve_first = np.array([[M.LINE_IDX, 10, 10] + [-1] * 14, [M.EOS_IDX] + [-1] * 16])
    write_vec(src / "sub" / "undecodable.h5", curve_first)
    proc = _cli(f"input={src}", f"out={tmp_path / 'out'}", "workers=1",
                f"hydra.run.dir={tmp_path / 'run'}")
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "skipping" in ln]
    assert len(lines) == 2, lines
    assert any("broken.json: cannot read JSON" in ln for ln in lines), lines
    assert any("undecodable.h5: " in ln and "curve before any SOL" in ln for ln in lines), lines
    out = tmp_path / "out"
    assert (out / "good.py").is_file() and (out / "sub" / "good.py").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["models"] == 4 and report["written"] == 2 and report["failed"] == 2
    assert set(report["failures"]) == {"broken.json", "sub/undecodable.h5"}
    # the vector's script is the vector's solid, the JSON's in its own units
    from deepcad_lit.cad.json_io import parse_json
    got = run_scripts([out / "good.py", out / "sub" / "good.py"], workers=1)
    assert compare(measure(build_solid(parse_json(docs[0]))), got[0]) == []
    assert compare(measure(build_solid(vecs[1])), got[1]) == []


def test_one_bad_file_is_the_jobs_one_clear_error(tmp_path):
    (tmp_path / "broken.json").write_text("{")
    proc = _cli(f"input={tmp_path / 'broken.json'}", f"out={tmp_path / 'out'}", "workers=0",
                f"hydra.run.dir={tmp_path / 'run'}", check=False)
    assert proc.returncode == 2
    assert "broken.json" in proc.stderr and "cannot read JSON" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_data_folder_becomes_code_jsonl_in_its_splits_order(procedural, tmp_path):
    from deepcad_lit.tasks.to_code import to_code

    _, vecs = procedural
    data = tmp_path / "data"
    ids = [f"0000/0000000{k}" for k in range(len(vecs))]
    for mid, vec in zip(ids, vecs):
        write_vec(data / "cad_vec" / f"{mid}.h5", vec)
    # the split lists them out of order, one not at all, and one absent from the folder
    split = {"train": [ids[3], ids[0], "9999/99999999"], "validation": [ids[5]],
             "test": [ids[2], ids[1]]}
    (data / "train_val_test_split.json").write_text(json.dumps(split))
    report = to_code(data, tmp_path / "out", workers=0, progress=False)
    assert report["written"] == len(ids) and report["failed"] == 0
    lines = [json.loads(ln) for ln in (tmp_path / "out" / "code.jsonl").read_text().splitlines()]
    assert [(r["id"], r["split"]) for r in lines] == [
        (ids[3], "train"), (ids[0], "train"), (ids[5], "validation"), (ids[2], "test"),
        (ids[1], "test"), (ids[4], None)]
    for r in lines:
        assert r["code"] == (tmp_path / "out" / f"{r['id']}.py").read_text()
    assert report["jsonl"] == {"path": str(tmp_path / "out" / "code.jsonl"), "lines": 6,
                               "train": 2, "validation": 1, "test": 2, "none": 1}


def test_a_killed_batch_resumes(procedural, tmp_path):
    """A batch killed while it writes (SIGKILL to its process group) leaves whole scripts
    and temporary files at most; a rerun writes the rest and keeps what was written."""
    _, vecs = procedural
    src, out = tmp_path / "in", tmp_path / "out"
    n = 90
    for k in range(n):
        write_vec(src / f"m{k:03d}.h5", vecs[k % len(vecs)])
    env = dict(os.environ, DEEPCAD_ROOT=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "deepcad_lit", "task=to_code", f"input={src}",
                             f"out={out}", "workers=1", "progress=false",
                             f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if out.is_dir() and len(list(out.glob("m*.py"))) >= 3:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("m*.py")}
    assert 3 <= len(before) < n, len(before)
    for p in out.glob("m*.py"):                       # every script there is whole
        assert p.read_text().endswith("part.bounding_box().diagonal)\n")
    from deepcad_lit.tasks.to_code import to_code
    report = to_code(src, out, workers=1, progress=False)
    assert report["already_there"] == len(before)
    assert report["written"] == n - len(before) and report["failed"] == 0
    assert len(list(out.glob("m*.py"))) == n
    assert not list(out.glob(".tmp-*"))
    assert {p: t for p, t in ((p.name, p.stat().st_mtime_ns) for p in out.glob("m*.py"))
            if p in before} == before
    got = run_scripts([out / "m000.py", out / f"m{n - 1:03d}.py"], workers=1)
    assert compare(measure(build_solid(vecs[0])), got[0]) == []
    assert compare(measure(build_solid(vecs[(n - 1) % len(vecs)])), got[1]) == []


def test_reconstruct_writes_a_script_beside_each_result_that_builds(procedural, tmp_path):
    """task=reconstruct's scripts: beside each result file whose scored rows build (release
    protocol), the script of that solid; none where they do not; a rerun writes nothing."""
    from deepcad_lit.data.results import write_prediction
    from deepcad_lit.tasks.reconstruct import write_scripts

    _, vecs = procedural
    pad = lambda v: np.concatenate([v, np.tile(M.eos_row(), (60 - len(v), 1))])  # noqa: E731
    write_prediction(tmp_path, "0000/00000001", pad(vecs[0]), vecs[0])
    write_prediction(tmp_path, "0000/00000002", pad(vecs[2]), vecs[1])   # a wrong one
    junk = np.tile(M.eos_row(), (60, 1))
    junk[0, 0] = M.EXT_IDX                                               # no SOL: no solid
    write_prediction(tmp_path, "0000/00000003", junk, vecs[0])
    report = write_scripts(tmp_path, "release", workers=1)
    assert (report["written"], report["no_solid"], report["failed"]) == (2, 1, 0), report
    assert not (tmp_path / "0000_00000003.py").exists()
    got = run_scripts([tmp_path / "0000_00000001.py", tmp_path / "0000_00000002.py"], workers=1)
    assert compare(measure(build_solid(vecs[0])), got[0]) == []
    # the second is scored on the ground truth's rows: the prediction cut at its length
    from deepcad_lit.cad.sequence import release_rows
    rows = release_rows(pad(vecs[2])[:len(vecs[1]) - 1])
    assert compare(measure(build_solid(rows)), got[1]) == []
    assert write_scripts(tmp_path, "release", workers=1)["already_there"] == 2


def test_the_folder_check_finds_an_edited_script_and_a_missing_one(procedural, tmp_path):
    """benchmarks/code_check.py over a folder of model outputs (NAME.h5, NAME.step, NAME.py,
    as task=generate writes them): a script rebuilds its STEP file's solid, an edited one
    differs, a STEP file without its script is named."""
    import re

    from conftest import load_benchmark
    from deepcad_lit.cad.artifacts import export_model
    from deepcad_lit.runs.generation import write_generated

    _, vecs = procedural
    for k in range(3):
        path = write_generated(tmp_path / "models" / f"{k:06d}.h5", f"{k:06d}", vecs[k])
        export_model(str(path), 8, 0, stl=False, png=False, code=True)
    (tmp_path / "models" / "000002.py").unlink()
    edited = tmp_path / "models" / "000001.py"
    text = edited.read_text()
    edited.write_text(re.sub(r"^(extrude_1_depth = )(\S+)",
                             lambda m: m.group(1) + repr(3 * float(m.group(2))), text,
                             count=1, flags=re.M))
    out = load_benchmark("code_check").check_folder(tmp_path, workers=1)
    assert out["step_files"] == 3 and out["scripts"] == 2 and out["equal"] == 1
    assert list(out["different"]) == ["models/000001.py"] and not out["failed"]
    assert out["step_without_script"] == ["models/000002.step"]
