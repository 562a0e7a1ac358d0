"""deepcad_lit.cad.code: a model as a standalone build123d script that rebuilds build_solid's
solid, run in fresh processes (deepcad_lit.cad.code_check), edited through its named
parameters, on hand-made, procedural and real models."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import convert_vectors

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.code import model_code
from deepcad_lit.cad.code_check import compare, measure, measure_step, run_scripts
from deepcad_lit.cad.curves import Arc, Circle, Line, Loop, Profile
from deepcad_lit.cad.errors import CADFormatError, InvalidSolidError
from deepcad_lit.cad.plane import SketchPlane
from deepcad_lit.cad.sequence import CADSequence, Extrude
from deepcad_lit.cad.solid import build_solid, construct

XY = SketchPlane(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                 np.array([0, 0, 1.0]))
DEPTH, HOLE_R, CUT_R, CUT_DEPTH = 0.2, 0.1, 0.05, 0.08


def _p(x, y):
    return np.array([x, y], dtype=np.float64)


def plate(depth: float = DEPTH, hole: float | None = HOLE_R) -> Extrude:
    """A plate: a rectangle whose right end is a half disc (an arc), with a circular hole."""
    a, b, c, d = _p(-0.5, -0.25), _p(0.25, -0.25), _p(0.25, 0.25), _p(-0.5, 0.25)
    outer = Loop([Line(a, b), Arc.from_ends(b, c, math.pi, True), Line(c, d), Line(d, a)])
    loops = [outer] + ([Loop([Circle(_p(-0.2, 0.0), hole)])] if hole else [])
    profile = Profile(loops)
    return Extrude(profile, XY, profile.bbox_size(), depth)


def cut_from_top(radius: float = CUT_R, depth: float = CUT_DEPTH) -> Extrude:
    """A blind circular pocket cut down from the plate's top face into its round end."""
    top = SketchPlane(np.array([0.0, 0.0, DEPTH]), XY.x_axis, XY.y_axis, XY.normal)
    profile = Profile([Loop([Circle(_p(0.3, 0.0), radius)])])
    return Extrude(profile, top, profile.bbox_size(), -depth, operation=M.CUT)


def hand_model() -> CADSequence:
    return CADSequence([plate(), cut_from_top()], None, True, "plate")


def write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / f"{name}.py"
    path.write_text(text)
    return path


def assert_same(ref: dict, got: dict, rtol: float = 1e-9) -> None:
    assert compare(ref, got, rtol) == [], (ref, got)


def test_a_script_rebuilds_the_solid_in_a_fresh_process(tmp_path):
    """The hand-made model's script, run in a runner (a fresh process that never imports
    deepcad_lit), gives build_solid's solid; beside it, in the same runners: a script whose
    curve no longer joins fails with the curve named, and one that imports deepcad_lit
    fails as not standalone while the next script still runs."""
    seq = hand_model()
    text = model_code(seq, "plate")
    broken = text.replace("line((0.25, 0.25), (-0.5, 0.25))", "line((0.25, 0.3), (-0.5, 0.25))")
    assert broken != text
    uses = "import deepcad_lit\nfrom build123d import Box\npart = Box(1, 1, 1)\n"
    box = "from build123d import Box\npart = Box(1, 2, 3)\n"
    got, bad, imports, plain = run_scripts(
        [write(tmp_path, "plate", text), write(tmp_path, "broken", broken),
         write(tmp_path, "uses", uses), write(tmp_path, "box", box)], workers=1)
    assert "error" not in got, got
    ref = measure(build_solid(seq))
    assert got["faces"] == ref["faces"]
    assert_same(ref, got)
    # the pocket is there: the volume is the plate's minus the pocket's
    plate_only = measure(build_solid(CADSequence([plate()], None, True)))
    assert got["volume"] == pytest.approx(plate_only["volume"] - math.pi * CUT_R ** 2
                                          * CUT_DEPTH, rel=1e-9)
    assert "curve 2 of a loop ends where the next does not start" in bad["error"]
    assert "deepcad_lit" in imports["error"]          # not standalone (or not importable)
    assert plain["volume"] == pytest.approx(6.0) and plain["faces"] == 6


def test_the_script_reads_as_the_model(tmp_path):
    """Named parameters at the top; one statement per curve, with its points; the plane's
    numbers; the extent and the boolean; part exported when run as a program."""
    text = model_code(hand_model(), "plate")
    params = text.split("# --- parameters")[1].split("# --- construction")[0]
    for name, value in (("extrude_1_depth", DEPTH), ("sketch_1_circle_1_radius", HOLE_R),
                        ("extrude_2_depth", -CUT_DEPTH), ("sketch_2_circle_1_radius", CUT_R)):
        assert re.search(rf"^{name} = {re.escape(repr(value))}\s", params, re.M), name
    body = text.split("def as_part")[1]
    assert len(re.findall(r"^    line\(", body, re.M)) == 3
    assert len(re.findall(r"^    arc\(", body, re.M)) == 1
    assert body.count("circle((") == 2
    assert "origin=(0.0, 0.0, 0.2)" in body and "normal=(0.0, 0.0, 1.0)" in body
    assert "# --- extrusion 2: cut, one-sided ---" in body
    assert "body = cut(body, solid_2)" in body
    assert "start_1, length_1 = one_sided(extrude_1_depth)" in body
    # one statement per curve plus the header: the body holds no more lines than that
    statements = [ln for ln in body.splitlines()[3:] if ln.strip() and not ln.startswith("#")]
    assert len(statements) < 4 * 2 + 4 + 6 * 2 + 12


def test_running_the_script_writes_step_and_stl(tmp_path):
    seq = hand_model()
    path = write(tmp_path, "plate", model_code(seq, "plate"))
    subprocess.run([sys.executable, "-I", str(path), str(tmp_path / "out")], check=True,
                   timeout=300)
    assert (tmp_path / "out" / "plate.stl").stat().st_size > 0
    ref = measure(build_solid(seq))
    got = measure_step(tmp_path / "out" / "plate.step")
    assert compare(ref, got, 1e-6) == []


def _edit(text: str, name: str, value: float) -> str:
    new, n = re.subn(rf"^{name} = \S+", f"{name} = {value!r}", text, flags=re.M)
    assert n == 1, name
    return new


def test_editing_a_named_parameter_changes_the_part_as_it_should(tmp_path):
    """The plate's depth doubled: its box twice as tall and its volume doubled; its hole's
    radius changed: the volume changes by the hole's area difference times the depth; the
    pocket's radius changed: by the pocket's."""
    base = model_code(CADSequence([plate()], None, True, "p"), "p")
    full = model_code(hand_model(), "plate")
    edits = {
        "base": base,
        "deep": _edit(base, "extrude_1_depth", 2 * DEPTH),
        "hole": _edit(base, "sketch_1_circle_1_radius", 0.15),
        "full": full,
        "pocket": _edit(full, "sketch_2_circle_1_radius", 0.07),
    }
    got = dict(zip(edits, run_scripts([write(tmp_path, k, v) for k, v in edits.items()],
                                      workers=2)))
    assert all("error" not in g for g in got.values()), got
    b = got["base"]
    assert got["deep"]["bbox"][1][2] == pytest.approx(2 * DEPTH, rel=1e-12)
    assert got["deep"]["bbox"][0][2] == pytest.approx(0.0, abs=1e-12)
    assert got["deep"]["volume"] == pytest.approx(2 * b["volume"], rel=1e-9)
    assert b["volume"] - got["hole"]["volume"] == pytest.approx(
        math.pi * (0.15 ** 2 - HOLE_R ** 2) * DEPTH, rel=1e-9)
    assert got["full"]["volume"] - got["pocket"]["volume"] == pytest.approx(
        math.pi * (0.07 ** 2 - CUT_R ** 2) * CUT_DEPTH, rel=1e-9)
    # the rebuilt solids of the edits are build_solid's of the edited sequences
    assert_same(measure(build_solid(CADSequence([plate(2 * DEPTH)], None, True))), got["deep"])
    assert_same(measure(build_solid(CADSequence([plate(hole=0.15)], None, True))), got["hole"])


def _every_path() -> dict[str, CADSequence]:
    """Models for each way build_solid builds: a slab two profiles share (united as faces),
    symmetric and two-sided extents, an intersection, a join, an extrusion of no volume
    (skipped), a hole written the other way round."""
    square = lambda x, y, s: Loop([Line(_p(x, y), _p(x + s, y)), Line(_p(x + s, y), _p(x + s, y + s)),  # noqa: E731
                                   Line(_p(x + s, y + s), _p(x, y + s)), Line(_p(x, y + s), _p(x, y))])
    ext = lambda loops, **kw: Extrude(Profile(loops), XY, Profile(loops).bbox_size(), **kw)  # noqa: E731
    side = SketchPlane(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                       np.array([0, -1.0, 0]))
    cw_hole = Loop([Circle(_p(0.1, 0.1), 0.05)])
    cw_square = square(0.3, 0.3, 0.1).reversed()
    return {
        "slab": CADSequence([ext([square(0, 0, 0.2)], extent_one=0.1),
                             ext([square(0.3, 0, 0.2)], extent_one=0.1, operation=M.JOIN),
                             ext([square(0.6, 0, 0.2)], extent_one=0.1, operation=M.JOIN)],
                            None, True, "slab"),
        "extents": CADSequence([ext([square(0, 0, 0.5)], extent_one=0.1,
                                    extent_type=M.SYMMETRIC),
                                Extrude(Profile([square(0.1, -0.2, 0.2)]), side, 0.2, 0.3, 0.1,
                                        M.JOIN, M.TWO_SIDED),
                                Extrude(Profile([square(0.0, -0.3, 0.5)]), side, 0.5, 0.2, 0.2,
                                        M.INTERSECT, M.TWO_SIDED)], None, True, "extents"),
        "skipped": CADSequence([ext([square(0, 0, 0.5), cw_hole], extent_one=0.2),
                                ext([square(0.1, 0.1, 0.1)], extent_one=0.0, operation=M.CUT),
                                ext([square(0.2, 0.2, 0.5), cw_square], extent_one=-0.1,
                                    operation=M.JOIN)], None, True, "skipped"),
    }


def test_every_way_of_building_gives_the_same_solid(tmp_path):
    models = _every_path()
    paths, refs = [], []
    for name, seq in models.items():
        part, record = construct(seq)
        refs.append(measure(part))
        text = model_code(seq, name)
        if name == "slab":
            assert any(len(g) > 1 for _, groups in record.steps for g in groups)
            assert "faces_1 = unite(face_1, face_2, face_3)" in text
        if name == "skipped":
            assert record.skipped == [1] and "extrusion 2 (cut) sweeps no volume" in text
        paths.append(write(tmp_path, name, text))
    for ref, got in zip(refs, run_scripts(paths, workers=2)):
        assert got.get("faces") == ref["faces"], got
        assert_same(ref, got)


def test_procedural_models_and_their_vectors(tmp_path):
    """Procedural models in their own units and as decoded vectors (normalised, and x 10)."""
    from deepcad_lit.cad.json_io import parse_json
    from deepcad_lit.data import procedural as P

    paths, refs = [], []
    for i in range(3):
        seq = parse_json(P.generate_model(P.model_rng(3, i)), f"p{i}")
        vec = seq.to_vector()
        decoded = CADSequence.from_vector(vec)
        ten = CADSequence([e.scaled(10.0) for e in decoded.extrudes], None, True)
        for tag, model, ref_seq, kw in (("json", seq, seq, {}), ("vec", vec, decoded, {}),
                                        ("vec10", vec, ten, {"scale": 10.0})):
            try:
                ref = measure(build_solid(ref_seq))
            except InvalidSolidError:           # quantisation may break a model: no script
                with pytest.raises(InvalidSolidError):
                    model_code(model, f"p{i}", **kw)
                continue
            refs.append(ref)
            paths.append(write(tmp_path, f"p{i}_{tag}", model_code(model, f"p{i}", **kw)))
    assert len(paths) >= 6
    for ref, got in zip(refs, run_scripts(paths, workers=2)):
        assert got.get("faces") == ref["faces"], got
        assert_same(ref, got)


def test_real_models_in_both_units(deepcad_json_dir, tmp_path):
    """Real models of cad_json/0001, as JSON (model units) and as converted vectors."""
    from deepcad_lit.cad.json_io import load_json

    paths, refs = [], []
    first = convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:24])
    # and two whose profile makes no valid face (build_solid fills its region piece by piece)
    vectors = {**dict(list(first.items())[:6]),
               **convert_vectors([deepcad_json_dir / f"{s}.json" for s in ("00019719",
                                                                          "00010121")])}
    assert len(vectors) == 8
    for stem, vec in vectors.items():
        src = deepcad_json_dir / f"{stem}.json"
        refs.append(measure(build_solid(load_json(src))))
        text = model_code(src)
        assert "Units: the model's own" in text
        paths.append(write(tmp_path, f"{stem}_json", text))
        refs.append(measure(build_solid(vec)))
        text = model_code(vec, stem)
        assert "Units: DeepCAD's normalised frame" in text
        assert (stem in ("00019719", "00010121")) == ("= filled(plane_1" in text), stem
        paths.append(write(tmp_path, f"{stem}_vec", text))
    for ref, got in zip(refs, run_scripts(paths, workers=2)):
        assert got.get("faces") == ref["faces"], got
        assert_same(ref, got)


def test_no_script_without_a_model_or_a_solid():
    bad = np.array([[M.LINE_IDX] + [0] * 16, [M.EOS_IDX] + [-1] * 16])    # a curve before SOL
    with pytest.raises(CADFormatError, match="curve before any SOL"):
        model_code(bad, "bad")
    flat = CADSequence([plate(depth=0.0)], None, True, "flat")
    with pytest.raises(InvalidSolidError, match="degenerate extrusion"):
        model_code(flat, "flat")
