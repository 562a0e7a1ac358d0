"""The procedural generator: determinism, every model valid end to end, its bounding box,
statistics near the real data's, the dataset tree and its CLI."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from deepcad_lit.cad import macro as M
from deepcad_lit.cad import CADSequence, parse_json, read_vec
from deepcad_lit.cad.errors import CADError
from deepcad_lit.cad.solid import build_solid, check_solid, extent_range
from deepcad_lit.data import procedural as P

ROOT = Path(__file__).resolve().parents[1]
N_SAMPLE = 100


@pytest.fixture(scope="module")
def sample() -> list[dict]:
    """The first models of the dataset of seed 0 (what generate_dataset writes for them)."""
    return [P.generate_model(P.model_rng(0, i)) for i in range(N_SAMPLE)]


@pytest.fixture(scope="module")
def sample_seqs(sample) -> list[CADSequence]:
    return [parse_json(doc, f"model {i}") for i, doc in enumerate(sample)]


def _box(doc: dict) -> np.ndarray:
    b = doc["properties"]["bounding_box"]
    return np.array([[b[k][a] for a in "xyz"] for k in ("min_point", "max_point")], float)


def _solid_box(part) -> np.ndarray:
    bb = part.bounding_box(optimal=True)
    return np.array([[bb.min.X, bb.min.Y, bb.min.Z], [bb.max.X, bb.max.Y, bb.max.Z]])


def _prism_box(ext) -> np.ndarray:
    """The world box of one extrusion, from its profile's exact 2D box (exact when the plane's
    axes are world axes)."""
    box2 = ext.profile.bbox()
    lo, hi = extent_range(ext)
    pts = np.stack([ext.plane.to_world(np.array([u, v])) + h * ext.plane.normal
                    for u in box2[:, 0] for v in box2[:, 1] for h in (lo, hi)])
    return np.stack([pts.min(0), pts.max(0)])


def _axis_aligned(plane) -> bool:
    return all(np.sum(np.abs(a) > 1 - 1e-9) == 1 for a in (plane.x_axis, plane.y_axis))


# --- determinism -------------------------------------------------------------------------

def test_same_seed_gives_identical_json():
    a = [json.dumps(P.generate_model(P.model_rng(7, i))) for i in range(5)]
    b = [json.dumps(P.generate_model(P.model_rng(7, i))) for i in range(5)]
    assert a == b
    other = [json.dumps(P.generate_model(P.model_rng(8, i))) for i in range(5)]
    assert all(x != y for x, y in zip(a, other))
    assert len(set(a)) == len(a)             # models of one seed differ from each other


def test_generate_model_depends_only_on_rng_state():
    rng = np.random.default_rng(123)
    first = P.generate_model(rng)
    again = P.generate_model(np.random.default_rng(123))
    assert json.dumps(first) == json.dumps(again)


# The sha256 of the release vectors of models 0..n-1 of seed 0, one (rows, 17) int64 array
# each, concatenated (little-endian): computed with the generator as one module before it
# became a package, so a refactor that changes one draw, one rejection or one quantised
# value fails here. A change meant to give other models bumps GENERATOR_VERSION and these.
SEED0_VECTORS_SHA256 = {
    200: "0295e51d16e4ae44cad6ce28329a7375b9bb1d17acbc031dbfd37a37e4dee0a5",
    2000: "06e4a61256a176a3a0bf0bfd0a08af976dbd2afa2f8f066b1c35a37721b93e1d",
}


def _vectors_sha256(n: int) -> str:
    vecs = [parse_json(P.generate_model(P.model_rng(0, i)), f"model {i}").to_vector("release")
            for i in range(n)]
    data = np.ascontiguousarray(np.concatenate(vecs), dtype="<i8")
    return hashlib.sha256(data.tobytes()).hexdigest()


def test_first_200_models_of_seed_0_are_the_recorded_ones():
    assert P.GENERATOR_VERSION == 1
    assert _vectors_sha256(200) == SEED0_VECTORS_SHA256[200]


@pytest.mark.slow
def test_first_2000_models_of_seed_0_are_the_recorded_ones():
    assert _vectors_sha256(2000) == SEED0_VECTORS_SHA256[2000]


# --- every model valid end to end ----------------------------------------------------------

def test_sample_parses_converts_within_limits_and_round_trips(sample_seqs):
    for seq in sample_seqs:
        vec = seq.to_vector("release")
        assert vec.ndim == 2 and vec.shape[1] == M.N_COLS and len(vec) <= M.MAX_TOTAL_LEN, seq.name
        assert vec[-1, 0] == M.EOS_IDX and np.count_nonzero(vec[:, 0] == M.EOS_IDX) == 1, seq.name
        assert 1 <= np.count_nonzero(vec[:, 0] == M.EXT_IDX) <= M.MAX_N_EXT, seq.name
        assert vec.min() >= M.PAD_VAL and vec[:, 1:].max() < M.ARGS_DIM, seq.name
        unused = ~M.CMD_ARGS_MASK[vec[:, 0]]
        assert np.all(vec[:, 1:][unused] == M.PAD_VAL), seq.name
        back = CADSequence.from_vector(vec, seq.name).to_vector("release")
        np.testing.assert_array_equal(back, vec, err_msg=seq.name)


def test_sample_builds_valid_solids_whose_box_is_the_json_box(sample, sample_seqs):
    for doc, seq in zip(sample, sample_seqs):
        part = check_solid(build_solid(seq), seq.name)
        assert len(part.solids()) >= 1
        box, json_box = _solid_box(part), _box(doc)
        size = float(np.max(json_box[1] - json_box[0]))
        np.testing.assert_allclose(json_box, box, rtol=0, atol=1e-9 * size + 1e-12, err_msg=seq.name)


def test_json_box_against_the_analytic_box_of_the_extrusions(sample_seqs):
    """Purely additive models on axis-aligned planes: the box is the union of the extrusions'
    boxes, exactly. Any model: the box lies inside that union (cuts only remove)."""
    exact = 0
    for seq in sample_seqs:
        boxes = np.stack([_prism_box(e) for e in seq.extrudes if e.operation in (M.NEW_BODY, M.JOIN)])
        union = np.stack([boxes[:, 0].min(0), boxes[:, 1].max(0)])
        size = float(np.max(union[1] - union[0]))
        tol = 1e-9 * size
        # after a boolean with intersection curves the kernel's optimal box may stand out by
        # its tolerance (Precision::Confusion, 1e-7 model units)
        out = tol + 1.5e-7
        assert np.all(seq.bbox[0] >= union[0] - out) and np.all(seq.bbox[1] <= union[1] + out), seq.name
        additive = all(e.operation in (M.NEW_BODY, M.JOIN) for e in seq.extrudes)
        if additive and all(_axis_aligned(e.plane) for e in seq.extrudes):
            np.testing.assert_allclose(seq.bbox, union, rtol=0, atol=tol, err_msg=seq.name)
            exact += 1
    assert exact >= N_SAMPLE // 4, f"only {exact} purely additive, axis-aligned models to check"


def test_decoded_vectors_mostly_build_too(sample_seqs):
    """The quantised vectors (what a model trains on) decode to valid solids as well."""
    ok = 0
    for seq in sample_seqs:
        try:
            build_solid(seq.to_vector("release"))
            ok += 1
        except CADError:
            pass
    assert ok / len(sample_seqs) >= 0.95


def test_documents_carry_every_key_of_the_schema(sample):
    doc = sample[0]
    assert set(doc) == {"entities", "properties", "sequence"}
    kinds = {item["type"] for item in doc["sequence"]}
    assert kinds <= {"Sketch", "ExtrudeFeature"} and "ExtrudeFeature" in kinds
    for item in doc["sequence"]:
        ent = doc["entities"][item["entity"]]
        assert ent["type"] == item["type"]
        if ent["type"] == "Sketch":
            t = ent["transform"]
            x, y, z = (np.array([t[k][a] for a in "xyz"]) for k in ("x_axis", "y_axis", "z_axis"))
            np.testing.assert_allclose(np.cross(x, y), z, atol=1e-12)     # right-handed
            np.testing.assert_allclose([x @ x, y @ y, x @ y], [1, 1, 0], atol=1e-12)
        else:
            assert ent["start_extent"]["type"] == "ProfilePlaneStartDefinition"
            assert ent["operation"] in M.EXTRUDE_OPERATIONS and ent["extent_type"] in M.EXTENT_TYPES
            for ref in ent["profiles"]:
                assert ref["profile"] in doc["entities"][ref["sketch"]]["profiles"]


def test_sample_covers_the_promised_variety(sample_seqs):
    ops, extents, curves = set(), set(), set()
    off_axis = holes = multi = 0
    for seq in sample_seqs:
        multi += len(seq.extrudes) > 1
        for e in seq.extrudes:
            ops.add(e.operation)
            extents.add(e.extent_type)
            off_axis += not (abs(e.plane.normal[2]) > 1 - 1e-9 and abs(e.plane.x_axis[0]) > 1 - 1e-9)
            holes += len(e.profile.loops) > 1
            curves |= {type(c).__name__ for lp in e.profile.loops for c in lp.curves}
    assert {M.NEW_BODY, M.JOIN, M.CUT} <= ops
    assert extents == {M.ONE_SIDED, M.SYMMETRIC, M.TWO_SIDED}
    assert curves == {"Line", "Arc", "Circle"}
    assert off_axis > 0 and holes > 0 and multi > 0


def test_sizes_are_realistic_metres(sample_seqs):
    sizes = np.array([np.max(np.abs(s.bbox)) for s in sample_seqs])
    assert 0.002 < np.min(sizes) and np.max(sizes) < 5.0
    assert 0.01 < np.median(sizes) < 0.3          # real: median 0.053 m


# --- statistics near the real data's -------------------------------------------------------

def _tv(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * float(np.abs(a - b).sum())


def test_statistics_near_the_real_data(sample_seqs, deepcad_json_dir):
    generated = P.vector_statistics([s.to_vector() for s in sample_seqs])
    real = P.reference_statistics(deepcad_json_dir, max_files=400, workers=1)
    assert real["n_converted"] > 200
    hg, hr = P.histograms(generated), P.histograms(real)
    assert _tv(hg["n_ext"], hr["n_ext"]) < 0.15, P.format_comparison(generated, real)
    assert _tv(hg["seq_len"], hr["seq_len"]) < 0.25, P.format_comparison(generated, real)
    assert abs(np.mean(generated["seq_len"]) / np.mean(real["seq_len"]) - 1) < 0.3
    cg, cr = P.curve_shares(generated), P.curve_shares(real)
    for k in cg:
        assert abs(cg[k] - cr[k]) < 0.08, (k, cg, cr)
    lg, lr = generated["loops_per_profile"], real["loops_per_profile"]
    assert abs(np.mean(lg == 1) - np.mean(lr == 1)) < 0.1


def test_statistics_check_can_fail():
    """The comparison above tells a poor generator apart: all single rectangles."""
    rect = np.array([[M.SOL_IDX] + [-1] * 16] + [[M.LINE_IDX, 1, 1] + [-1] * 14] * 4
                    + [[M.EXT_IDX] + [-1] * 5 + [128] * 9 + [0, 0]] + [[M.EOS_IDX] + [-1] * 16])
    poor = P.histograms(P.vector_statistics([rect] * 50))
    ours = P.histograms(P.vector_statistics([parse_json(P.generate_model(P.model_rng(0, i))).to_vector()
                                             for i in range(30)]))
    assert _tv(poor["n_ext"], ours["n_ext"]) > 0.15 or _tv(poor["seq_len"], ours["seq_len"]) > 0.25


# --- the dataset tree ----------------------------------------------------------------------

def _tree(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.suffix in (".json", ".h5") and p.name not in ("generate_report.json",)}


def test_generate_dataset_writes_the_release_layout_and_resumes(tmp_path):
    out = tmp_path / "proc"
    report = P.generate_dataset(out, 20, seed=3, workers=1)
    assert report["written"] == 20 and report["failed"] == 0 and report["resumed"] == 0
    split = json.loads((out / "train_val_test_split.json").read_text())
    assert set(split) == {"train", "validation", "test"}
    assert (len(split["train"]), len(split["validation"]), len(split["test"])) == (18, 1, 1)
    ids = sorted(split["train"] + split["validation"] + split["test"])
    assert ids == [P.model_id(i) for i in range(20)] and ids[3] == "0000/00000003"
    for mid in ids:
        doc = json.loads((out / "cad_json" / f"{mid}.json").read_text())
        assert doc == json.loads(json.dumps(P.generate_model(P.model_rng(3, int(mid[5:])))))
        np.testing.assert_array_equal(read_vec(out / "cad_vec" / f"{mid}.h5"),
                                      parse_json(doc).to_vector("release"))
    assert not list(out.rglob(".tmp-*"))                       # nothing half-written left
    before = _tree(out)
    # resume: a removed vector is made again, the rest is kept as it is
    (out / "cad_vec" / "0000" / "00000005.h5").unlink()
    again = P.generate_dataset(out, 20, seed=3, workers=1)
    assert again["written"] == 1 and again["resumed"] == 19
    assert _tree(out) == before
    with pytest.raises(ValueError, match="seed"):
        P.generate_dataset(out, 20, seed=4, workers=1)


def test_generate_dataset_is_the_same_whatever_the_workers(tmp_path):
    P.generate_dataset(tmp_path / "one", 10, seed=1, workers=1)
    P.generate_dataset(tmp_path / "two", 10, seed=1, workers=2, chunk=2)
    assert _tree(tmp_path / "one") == _tree(tmp_path / "two")


# --- the task and its CLI ------------------------------------------------------------------

def _task_cfg(out: Path, shared: Path, **kw):
    cfg = OmegaConf.load(ROOT / "conf" / "task" / "generate_data.yaml")
    cfg.merge_with({"n": 8, "out": str(out), "seed": 0, "workers": 1,
                    "paths": {"shared_dir": str(shared)}, **kw})
    return cfg


def test_task_run_writes_the_tree_and_prints_its_statistics(tmp_path, caplog):
    from deepcad_lit.tasks.generate_data import run
    caplog.set_level("INFO")
    report = run(_task_cfg(tmp_path / "proc", tmp_path / "no-shared-data"))
    assert report["written"] == 8
    assert (tmp_path / "proc" / "train_val_test_split.json").is_file()
    assert len(list((tmp_path / "proc" / "cad_vec").rglob("*.h5"))) == 8
    text = caplog.text
    assert "models/s" in text and "extrusions per model" in text and "sequence length" in text
    assert "real:" not in text                        # no real data: its own statistics only


def test_task_run_compares_with_the_real_data(tmp_path, caplog, shared_data):
    from deepcad_lit.tasks.generate_data import run
    caplog.set_level("INFO")
    report = run(_task_cfg(tmp_path / "proc", shared_data, reference_max_files=40))
    assert report["statistics"]["real"] is not None
    assert "real:" in caplog.text


def _missing_config_groups() -> list[str]:
    """Groups of the root defaults list whose chosen file is absent (the task does not use
    them; the CLI test drops them with ``~group`` rather than not running)."""
    root = OmegaConf.load(ROOT / "conf" / "config.yaml")
    missing = []
    for entry in root.defaults:
        if not OmegaConf.is_dict(entry):
            continue
        for group, choice in entry.items():
            if choice is None or group.startswith("optional") or group == "task":
                continue
            if not (ROOT / "conf" / group / f"{choice}.yaml").exists():
                missing.append(group)
    return missing


def test_cli_writes_the_tree(tmp_path):
    out = tmp_path / "proc"
    env = dict(os.environ, DEEPCAD_SHARED=str(tmp_path / "none"), DEEPCAD_ROOT=str(ROOT))
    drop = [f"~{group}" for group in _missing_config_groups()]
    proc = subprocess.run([sys.executable, "-m", "deepcad_lit", "task=generate_data", "n=6", f"out={out}",
                           "seed=2", "workers=1", f"hydra.run.dir={tmp_path / 'run'}", *drop],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    split = json.loads((out / "train_val_test_split.json").read_text())
    assert sum(len(v) for v in split.values()) == 6
    assert len(list((out / "cad_json").rglob("*.json"))) == 6
    assert "models/s" in proc.stdout + proc.stderr


# --- the full check ------------------------------------------------------------------------

@pytest.mark.slow
def test_two_thousand_models_are_at_least_99_percent_valid(tmp_path):
    out = tmp_path / "proc"
    report = P.generate_dataset(out, 2000, seed=0)
    assert report["failed"] == 0, report["failures"]
    assert report["first_draw_valid"] >= 0.99, report["rejections"]
    # an independent look at every 10th model from disk: parses, converts, builds, same box
    for r in report["results"][::10]:
        doc = json.loads((out / "cad_json" / f"{r.id}.json").read_text())
        seq = parse_json(doc, r.id)
        np.testing.assert_array_equal(seq.to_vector(), read_vec(out / "cad_vec" / f"{r.id}.h5"))
        box = _solid_box(build_solid(seq))
        np.testing.assert_allclose(_box(doc), box, atol=1e-9 * float(np.max(box[1] - box[0])))
