"""``python -m deepcad_lit task=render``: a folder with a STEP file, a DeepCAD JSON, a vector
file and corrupt files renders to PNGs and a gallery, names the failures, resumes, and a
missing input is one clear error."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "DEEPCAD_ROOT": str(cwd)}
    env.pop("HYDRA_FULL_ERROR", None)
    return subprocess.run([sys.executable, "-m", "deepcad_lit", "task=render", *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300)


def test_render_a_folder(deepcad_json_dir, tmp_path):
    from deepcad_lit.cad import build_solid, export_step, load_json, write_vec

    src = tmp_path / "models"
    (src / "nested").mkdir(parents=True)
    json_file = src / "00010065.json"
    json_file.write_bytes((deepcad_json_dir / "00010065.json").read_bytes())
    export_step(build_solid(load_json(deepcad_json_dir / "00010008.json")),
                src / "nested" / "part.step")
    write_vec(src / "nested" / "00010010.h5",
              load_json(deepcad_json_dir / "00010010.json").to_vector("release"))
    (src / "nested" / "corrupt.json").write_text('{"entities": ')
    (src / "notes.txt").write_text("not a model")           # not an input: ignored
    out = tmp_path / "pictures"

    proc = _cli([f"input={src}", f"out={out}", "workers=2", "size=96", "progress=false"],
                tmp_path)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs == {"00010065.png", "nested_part.png", "nested_00010010.png", "gallery.png"}
    with Image.open(out / "nested_part.png") as im:
        assert im.size == (96, 96)
        assert (np.asarray(im.convert("RGB")) < 250).any()
    with Image.open(out / "gallery.png") as im:
        assert im.size[0] > 2 * 96 and im.size[1] > 2 * 96           # 4 tiles: a 2 x 2 grid
    assert "corrupt.json" in log and "cannot read JSON" in log       # the failure, named
    assert str(out / "gallery.png") in log                          # where the pictures are
    report = json.loads((out / "render.json").read_text())
    assert (report["total"], report["rendered"], report["failed"]) == (4, 3, 1)
    bad = [m for m in report["models"] if m["reason"]]
    assert bad[0]["file"].endswith("corrupt.json") and bad[0]["png"] is None

    # A rerun keeps what is there: the PNGs are not rewritten, the failure is tried again.
    before = {p: p.stat().st_mtime_ns for p in out.glob("nested_*.png")}
    proc = _cli([f"input={src}", f"out={out}", "workers=0", "size=96", "progress=false"],
                tmp_path)                                   # (inline: only the corrupt one)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert "3 of 4 pictures already" in proc.stdout + proc.stderr
    assert {p: p.stat().st_mtime_ns for p in out.glob("nested_*.png")} == before


def test_missing_input_is_one_clear_error(tmp_path):
    proc = _cli([f"input={tmp_path / 'nowhere'}", f"out={tmp_path / 'out'}"], tmp_path)
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "nowhere" in errors[0] and "does not exist" in errors[0]
    assert "Traceback" not in proc.stderr


def test_render_draws_vectors_past_the_cube_whole(deepcad_json_dir, tmp_path):
    """Decoded shapes leave the normalised cube or shrink to a speck; each PNG shows the
    whole shape: nothing shaded on its border, never a blank tile."""
    from deepcad_lit.cad import load_json, macro as M, write_vec

    vec = load_json(deepcad_json_dir / "00010065.json").to_vector("release")   # one extrusion
    ext = vec[:, 0] == M.EXT_IDX
    variants = {"outside": dict(s=255, e1=255, p_x=250, p_y=250, p_z=220),   # wholly outside
                "across": dict(s=255, e1=255, p_x=230),                      # across its face
                "speck": dict(s=2, e1=130)}
    src = tmp_path / "vectors"
    src.mkdir()
    for name, levels in variants.items():
        v = vec.copy()
        for col, level in levels.items():
            v[ext, M.COL[col]] = level
        write_vec(src / f"{name}.h5", v)
    out = tmp_path / "pictures"
    proc = _cli([f"input={src}", f"out={out}", "workers=1", "size=96", "progress=false"],
                tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    for name in variants:
        with Image.open(out / f"{name}.png") as im:
            img = np.asarray(im.convert("RGB"))
        ring = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
        assert (ring == 255).all(), f"{name}: shaded pixels on the border"
        shaded = np.any(img < 250, axis=2)
        assert shaded.mean() > 0.02, f"{name}: blank"
        ys, xs = np.nonzero(shaded)
        assert max(np.ptp(xs), np.ptp(ys)) > 0.6 * 96, f"{name}: drawn too small"
    report = json.loads((out / "render.json").read_text())
    assert (report["rendered"], report["failed"]) == (3, 0)
