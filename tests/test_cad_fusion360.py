"""The Fusion 360 Gallery reader on the real files of ../shared/data/fusion360, and on edited
copies of one of them for what those files do not contain."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, CADSequence, macro as M
from deepcad_lit.cad.fusion360 import load_fusion360_json, parse_fusion360

INVALID = "SingleSketchExtrude_Invalid"


def _box(part) -> np.ndarray:
    b = part.bounding_box()
    return np.array([[b.min.X, b.min.Y, b.min.Z], [b.max.X, b.max.Y, b.max.Z]])


@pytest.fixture(scope="module")
def results(fusion360_dir):
    """{file stem: CADSequence or CADFormatError} over every file."""
    out = {}
    for path in sorted(fusion360_dir.glob("*.json")):
        try:
            out[path.stem] = load_fusion360_json(path)
        except CADFormatError as e:
            assert e.source == str(path), "the error names the file"
            out[path.stem] = e
    assert out
    return out


@pytest.fixture()
def single(fusion360_dir) -> dict:
    with open(fusion360_dir / "SingleSketchExtrude.json", encoding="utf-8") as f:
        return json.load(f)


def test_every_file_converts_or_is_skipped_with_its_reason(results):
    converted = {k: v for k, v in results.items() if isinstance(v, CADSequence)}
    skipped = {k: v for k, v in results.items() if isinstance(v, CADFormatError)}
    assert len(converted) + len(skipped) == len(results)
    print("\n" + "\n".join(f"  {k}: skipped, {e.reason}" for k, e in skipped.items()))
    # The one file built to be broken is the only one skipped, with a reason that says why.
    assert set(skipped) == {INVALID}
    reason = skipped[INVALID].reason
    assert "Sketch 'Sketch1'" in reason and "points lack" in reason


def test_converted_files_build_the_solid_fusion_describes(results, fusion360_dir):
    from deepcad_lit.cad.solid import build_solid
    for key, seq in results.items():
        if not isinstance(seq, CADSequence):
            continue
        with open(fusion360_dir / f"{key}.json", encoding="utf-8") as f:
            props = json.load(f)["properties"]
        part = build_solid(seq)
        # Fusion's own bounding box, volume and body count for the final design
        np.testing.assert_allclose(_box(part), seq.bbox, atol=1e-6 * np.abs(seq.bbox).max(), err_msg=key)
        assert part.volume == pytest.approx(props["volume"], rel=1e-6), key
        assert len(part.solids()) == props["body_count"], key


def test_converted_files_encode_and_their_vectors_build(results):
    from deepcad_lit.cad.solid import build_solid
    for key, seq in results.items():
        if not isinstance(seq, CADSequence):
            continue
        vec = seq.to_vector()
        assert vec[-1, 0] == M.EOS_IDX and len(vec) <= M.MAX_TOTAL_LEN
        part = build_solid(vec, key)
        # normalised: the box within the 0.75 margin of the unit cube
        assert np.abs(_box(part)).max() <= M.NORM_FACTOR + 0.05, key


def test_a_multi_profile_new_body_becomes_joins(results):
    seq = results["Z0DoubleProfileSketchExtrude_795c7869_0000"]
    assert [e.operation for e in seq.extrudes] == [M.NEW_BODY, M.JOIN]


def test_cuts_and_joins_follow_the_timeline(results):
    seq = results["Hexagon"]
    assert [e.operation for e in seq.extrudes] == [M.NEW_BODY, M.CUT, M.JOIN]
    # the file without a "sequence" reads the same from its timeline
    other = results["Z0HexagonCutJoin_RootComponent"]
    assert [e.operation for e in other.extrudes] == [M.NEW_BODY, M.CUT, M.JOIN]
    np.testing.assert_array_equal(seq.to_vector(), other.to_vector())


# --- what the files do not contain: edited copies ---------------------------------------------

def _extrude(data: dict) -> dict:
    return next(e for e in data["entities"].values() if e["type"] == "ExtrudeFeature")


def _y_range(data: dict) -> np.ndarray:
    from deepcad_lit.cad.solid import build_solid
    return _box(build_solid(parse_fusion360(data, "edited")))[:, 1]


def test_symmetric_and_two_sided_extents(single):
    # Sketch1 lies on the XZ plane with its normal along +y; extent_one is 1 cm.
    assert _y_range(single) == pytest.approx([0.0, 1.0])
    sym = copy.deepcopy(single)
    _extrude(sym)["extent_type"] = "SymmetricFeatureExtentType"
    _extrude(sym)["extent_one"]["is_full_length"] = False      # 1 cm on each side
    assert _y_range(sym) == pytest.approx([-1.0, 1.0])
    _extrude(sym)["extent_one"]["is_full_length"] = True       # 1 cm in all
    assert _y_range(sym) == pytest.approx([-0.5, 0.5])
    two = copy.deepcopy(single)
    _extrude(two)["extent_type"] = "TwoSidesFeatureExtentType"
    _extrude(two)["extent_two"] = {"distance": {"value": 0.25}, "taper_angle": {"value": 0.0},
                                   "type": "DistanceExtentDefinition"}
    assert _y_range(two) == pytest.approx([-0.25, 1.0])


def test_missing_bounding_box_comes_from_the_solid(single):
    expected = parse_fusion360(single, "with box").bbox
    del single["properties"]["bounding_box"]
    seq = parse_fusion360(single, "without box")
    np.testing.assert_allclose(seq.bbox, expected, atol=1e-9)


@pytest.mark.parametrize("edit, reason", [
    (lambda d: _extrude(d)["extent_one"]["taper_angle"].update(value=0.1), "taper angle"),
    (lambda d: _extrude(d).update(operation="NewComponentFeatureOperation"), "unsupported operation"),
    (lambda d: _extrude(d).update(start_extent={"type": "OffsetStartDefinition"}), "unsupported start extent"),
    (lambda d: _extrude(d)["extent_one"].update(type="ToEntityExtentDefinition"), "extent_one definition"),
    (lambda d: _extrude(d).update(extent_type="SymmetricFeatureExtentType"), "is_full_length"),
    (lambda d: next(e for e in d["entities"].values() if e["type"] == "Sketch")["profiles"]
     .popitem()[1], "lacks"),
    (lambda d: next(iter(next(iter(next(e for e in d["entities"].values() if e["type"] == "Sketch")
                                   ["profiles"].values()))["loops"][0]["profile_curves"]))
     .update(type="NurbsCurve3D"), "unsupported curve type 'NurbsCurve3D'"),
    (lambda d: d["entities"].update(x={"type": "FilletFeature", "name": "Fillet1"}) or
     d["timeline"].append({"index": 9, "entity": "x"}), "unsupported feature 'FilletFeature'"),
    (lambda d: d["entities"].pop(_extrude_id(d)) and None, "not in the file"),
])
def test_unsupported_content_is_skipped_with_a_reason(single, edit, reason):
    edit(single)
    with pytest.raises(CADFormatError, match=reason) as info:
        parse_fusion360(single, "edited.json")
    assert info.value.source == "edited.json"


def _extrude_id(data: dict) -> str:
    return next(k for k, e in data["entities"].items() if e["type"] == "ExtrudeFeature")


def test_unreadable_files_are_format_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CADFormatError, match="cannot read JSON") as info:
        load_fusion360_json(bad)
    assert info.value.source == str(bad)
    with pytest.raises(CADFormatError, match="malformed"):
        parse_fusion360({"entities": {}, "timeline": [{"entity": "a"}]}, "x")


def test_the_sequence_stands_in_for_a_missing_timeline(single):
    expected = parse_fusion360(single, "with timeline").to_vector()
    del single["timeline"]
    np.testing.assert_array_equal(parse_fusion360(single, "sequence only").to_vector(), expected)
    del single["sequence"]
    with pytest.raises(CADFormatError, match="neither timeline nor sequence"):
        parse_fusion360(single, "neither")


def test_non_finite_numbers_in_every_kind_of_field_are_refused(fusion360_dir, tmp_path):
    """NaN, +Infinity and -Infinity in every kind of numeric field of the real files (sketch
    points, profile curves, planes, extents, taper angles, the design's properties, the
    timeline): a CADFormatError naming the file, the entity and the field, by either reader."""
    from test_cad_json_io import (NON_FINITE, assert_names_file_entity_field, numeric_fields,
                                  with_value)

    from deepcad_lit.cad.fusion360 import load_cad_json

    docs = {p: json.loads(p.read_text()) for p in sorted(fusion360_dir.glob("*.json"))}
    kinds = numeric_fields(docs)
    text = "\n".join(kinds)
    for must in ("<Sketch>/points/<id>/x", "[Line3D]/start_point/y", "[Arc3D]/radius",
                 "<Sketch>/curves/<id>/start_angle", "transform/z_axis/z", "reference_plane",
                 "extent_one/distance/value", "extent_one/taper_angle/value",
                 "properties/bounding_box/max_point/z", "properties/volume",
                 "timeline/[]/index"):
        assert must in text, must
    for kind, (source, field) in kinds.items():
        doc = docs[source]
        for spelled, value in NON_FINITE.items():
            bad = tmp_path / source.name
            bad.write_text(json.dumps(with_value(doc, field, value)))
            for reader in (load_fusion360_json, load_cad_json):
                with pytest.raises(CADFormatError) as info:
                    reader(bad)
                assert_names_file_entity_field(info.value, bad, doc, field, spelled)
