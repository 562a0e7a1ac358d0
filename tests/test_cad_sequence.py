"""The vector encodings on the real data: conformance, conversion, round trip, planes."""

from __future__ import annotations

import json
import re
from collections import Counter

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, CADSequence, load_json, macro as M, read_vec
from deepcad_lit.cad.plane import axes_from_angles, plane_angles


@pytest.fixture(scope="module")
def converted(deepcad_json_dir):
    """{id: (sequence, release vector, faithful vector)} and {id: skip reason} for cad_json/0001."""
    ok, skipped = {}, {}
    for path in sorted(deepcad_json_dir.glob("*.json")):
        try:
            seq = load_json(path)
            ok[path.stem] = (seq, seq.to_vector("release"), seq.to_vector("faithful"))
        except CADFormatError as e:
            assert e.source == str(path), "the error names the file"
            skipped[path.stem] = e.reason
    return ok, skipped


def test_release_encoding_reproduces_every_reference_vector(reference_dir):
    paths = sorted((reference_dir / "cad_json").glob("*.json"))
    assert len(paths) == 70
    for path in paths:
        ref = read_vec(reference_dir / "cad_vec" / f"{path.stem}.h5")
        vec = load_json(path).to_vector("release")
        assert vec.shape == ref.shape, path.stem
        np.testing.assert_array_equal(vec, ref, err_msg=path.stem)


def test_every_file_converts_or_is_skipped_with_a_reason(converted, deepcad_json_dir):
    ok, skipped = converted
    assert len(ok) + len(skipped) == len(list(deepcad_json_dir.glob("*.json"))) == 1616
    # The release converts 1,409 of these files with its limits; we must not do worse.
    assert len(ok) >= 1409
    reasons = Counter(re.sub(r"\d+", "N", r) for r in skipped.values())
    assert set(reasons) <= {"N rows in a loop > N", "N extrusions > N", "N loops in a profile > N",
                            "N rows > N", "no extrusion"}, reasons


@pytest.mark.parametrize("encoding", ["release", "faithful"])
def test_vectors_are_well_formed(converted, encoding):
    ok, _ = converted
    for key, (seq, release, faithful) in ok.items():
        vec = release if encoding == "release" else faithful
        assert vec.dtype == np.int64 and vec.ndim == 2 and vec.shape[1] == M.N_COLS
        assert vec.shape[0] <= M.MAX_TOTAL_LEN
        assert vec[-1, 0] == M.EOS_IDX and (vec[:-1, 0] != M.EOS_IDX).all()
        used = M.CMD_ARGS_MASK[vec[:, 0]]
        args = vec[:, 1:]
        assert (args[~used] == M.PAD_VAL).all(), key
        assert ((args[used] >= 0) & (args[used] <= 255)).all(), key


@pytest.mark.parametrize("encoding", ["release", "faithful"])
def test_round_trip_from_vector_to_vector(converted, encoding):
    ok, _ = converted
    for key, (_, release, faithful) in ok.items():
        vec = release if encoding == "release" else faithful
        again = CADSequence.from_vector(M.pad_vector(vec)).to_vector(encoding)
        np.testing.assert_array_equal(again, vec, err_msg=key)


def test_encodings_differ_only_where_the_release_azimuth_is_flawed(converted):
    """The release's arctan flaw touches only planes whose normal has a negative x part."""
    ok, _ = converted
    n_differ = 0
    for key, (seq, release, faithful) in ok.items():
        ext_rows = np.flatnonzero(release[:, 0] == M.EXT_IDX)
        for ext, r in zip(seq.extrudes, ext_rows):
            flawed = round(float(ext.plane.normal[0]), 6) < 0
            same = np.array_equal(release[r], faithful[r])
            assert same != flawed, (key, ext.plane.normal)
            n_differ += flawed
        sketch = release[:, 0] != M.EXT_IDX
        np.testing.assert_array_equal(release[sketch], faithful[sketch])
    assert n_differ > 0


def test_faithful_planes_decode_where_onshape_put_them(converted):
    ok, _ = converted
    step = 2 * np.pi / M.ARGS_DIM
    for key, (seq, _, faithful) in list(ok.items())[:300]:
        decoded = CADSequence.from_vector(faithful)
        for ext, dec in zip(seq.extrudes, decoded.extrudes):
            n_true, n_dec = ext.plane.normal, dec.plane.normal
            # theta = pi itself quantises 1/256 short (format.md section 3 step 5)
            assert np.degrees(np.arccos(np.clip(n_true @ n_dec, -1, 1))) < np.degrees(2 * step), key
            assert np.degrees(np.arccos(np.clip(ext.plane.x_axis @ dec.plane.x_axis, -1, 1))) < 6, key


def test_plane_angles_invert_for_random_frames():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        if np.linalg.det(q) < 0:
            q[:, 2] *= -1
        x_axis, normal = q[:, 0], q[:, 2]
        n, x, _ = axes_from_angles(*plane_angles(normal, x_axis, "faithful"))
        # the axes are rounded to 6 decimals before taking angles (as the release does), so
        # the inverse holds to ~1e-5, far below one quantisation step (0.025 rad)
        np.testing.assert_allclose(n, normal, atol=1e-4)
        np.testing.assert_allclose(x, x_axis, atol=1e-4)


def _minimal_doc() -> dict:
    line = lambda a, b: {"type": "Line3D", "curve": "c", "start_point": {"x": a[0], "y": a[1], "z": 0.0},
                         "end_point": {"x": b[0], "y": b[1], "z": 0.0}}
    sq = [(0, 0), (1, 0), (1, 1), (0, 1)]
    curves = [line(sq[i], sq[(i + 1) % 4]) for i in range(4)]
    frame = {"origin": {"x": 0, "y": 0, "z": 0}, "x_axis": {"x": 1, "y": 0, "z": 0},
             "y_axis": {"x": 0, "y": 1, "z": 0}, "z_axis": {"x": 0, "y": 0, "z": 1}}
    dist = lambda v: {"distance": {"value": v}}
    return {
        "entities": {
            "S": {"type": "Sketch", "transform": frame,
                  "profiles": {"P": {"loops": [{"is_outer": True, "profile_curves": curves}]}}},
            "E": {"type": "ExtrudeFeature", "profiles": [{"sketch": "S", "profile": "P"}],
                  "operation": "NewBodyFeatureOperation", "extent_type": "OneSideFeatureExtentType",
                  "extent_one": dist(0.5), "extent_two": dist(0.0),
                  "start_extent": {"type": "ProfilePlaneStartDefinition"}},
        },
        "sequence": [{"index": 0, "type": "Sketch", "entity": "S"},
                     {"index": 1, "type": "ExtrudeFeature", "entity": "E"}],
        "properties": {"bounding_box": {"min_point": {"x": 0, "y": 0, "z": 0},
                                        "max_point": {"x": 1, "y": 1, "z": 0.5}}},
    }


def test_a_minimal_document_encodes_as_specified(tmp_path):
    path = tmp_path / "square.json"
    path.write_text(json.dumps(_minimal_doc()))
    vec = load_json(path).to_vector()
    assert vec[:, 0].tolist() == [M.SOL_IDX] + [M.LINE_IDX] * 4 + [M.EXT_IDX, M.EOS_IDX]
    # counter-clockwise from the bottom-left corner, start at (128, 128), size 95 levels
    assert vec[1:5, 1:3].tolist() == [[223, 128], [223, 223], [128, 223], [128, 128]]
    ext = vec[5, 1:]
    assert ext[M.ARG["s"]] == round(0.75 / 2 * 256)        # s = 1 * 0.75 -> 96
    assert ext[M.ARG["e1"]] == round((0.375 + 1) / 2 * 256)
    assert ext[M.ARG["b"]] == M.NEW_BODY and ext[M.ARG["u"]] == M.ONE_SIDED


@pytest.mark.parametrize("breakage, reason", [
    (lambda d: d.pop("sequence"), "missing key 'sequence'"),
    (lambda d: d["entities"]["S"]["profiles"]["P"]["loops"][0]["profile_curves"][0].update(type="BSpline3D"),
     "unsupported curve type 'BSpline3D'"),
    (lambda d: d["entities"]["E"].update(operation="Revolve"), "unsupported operation 'Revolve'"),
    (lambda d: d["entities"]["S"]["profiles"]["P"]["loops"][0]["profile_curves"].pop(1),
     "loop is not"),
    (lambda d: d["properties"]["bounding_box"].update(max_point={"x": 0, "y": 0, "z": 0}),
     "degenerate bounding box"),
])
def test_bad_input_raises_cadformaterror_naming_file_and_reason(tmp_path, breakage, reason):
    doc = _minimal_doc()
    breakage(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(CADFormatError) as err:
        load_json(path).to_vector()
    assert str(path) in str(err.value) and reason in str(err.value)


def test_unreadable_json_names_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(CADFormatError, match="broken.json: cannot read JSON"):
        load_json(path)


def test_malformed_vectors_raise_cadformaterror():
    with pytest.raises(CADFormatError, match="curve before any SOL"):
        CADSequence.from_vector(np.array([[M.LINE_IDX, 1, 2] + [-1] * 14]))
    with pytest.raises(CADFormatError, match="sketch rows after the last extrusion"):
        CADSequence.from_vector(np.array([[M.SOL_IDX] + [-1] * 16]))
    with pytest.raises(CADFormatError, match="shape"):
        CADSequence.from_vector(np.zeros((3, 5), dtype=int))
