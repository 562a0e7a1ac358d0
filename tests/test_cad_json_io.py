"""The DeepCAD JSON reader refuses numbers that are not finite: NaN, +Infinity and -Infinity
put into every kind of numeric field of real models of cad_json/0001 are each a
CADFormatError naming the file, the entity and the field.

``numeric_fields`` / ``with_value`` serve the Fusion 360 test too."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, load_json
from deepcad_lit.cad.json_io import check_finite_numbers, parse_json

NON_FINITE = {"NaN": float("nan"), "Infinity": float("inf"), "-Infinity": float("-inf")}


def _leaves(value, path=()):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, path + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _leaves(item, path + (i,))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield path


def field_kind(doc: dict, path: tuple) -> str:
    """The kind of a numeric field: its path with list indices and ids (keys that are not
    lower-case words) generalised, under the entity's type, a list item by its own type
    where it has one, e.g. ``<Sketch>/profiles/<id>/loops/[]/profile_curves/[Arc3D]/radius``."""
    out = []
    node = doc
    for i, key in enumerate(path):
        node = node[key]
        if isinstance(key, int):
            kind = node.get("type") if isinstance(node, dict) else None
            out.append(f"[{kind}]" if isinstance(kind, str) else "[]")
        elif i == 1 and path[0] == "entities":
            out.append(f"<{node.get('type')}>")
        elif not re.fullmatch(r"[a-z_]+", key):
            out.append("<id>")
        else:
            out.append(key)
    return "/".join(out)


def numeric_fields(docs: dict[Path, dict]) -> dict[str, tuple[Path, tuple]]:
    """{kind: (file, path of its first occurrence)} over the documents."""
    kinds: dict[str, tuple[Path, tuple]] = {}
    for path, doc in docs.items():
        for field in _leaves(doc):
            kinds.setdefault(field_kind(doc, field), (path, field))
    return kinds


def with_value(doc: dict, field: tuple, value) -> dict:
    """A deep copy of ``doc`` with the number at ``field`` replaced by ``value``."""
    out = copy.deepcopy(doc)
    node = out
    for key in field[:-1]:
        node = node[key]
    node[field[-1]] = value
    return out


def expected_where(doc: dict, field: tuple) -> tuple[str, str]:
    """(the entity's words, the field's words) the error must hold."""
    keys = field[2:] if field[0] == "entities" else field
    text = ""
    for key in keys:
        text += f"[{key}]" if isinstance(key, int) else (f".{key}" if text else str(key))
    return (f"(entity {field[1]})" if field[0] == "entities" else "the document"), text


def assert_names_file_entity_field(error: CADFormatError, path: Path, doc: dict,
                                   field: tuple, spelled: str) -> None:
    message = str(error)
    entity, where = expected_where(doc, field)
    assert message.startswith(f"{path}: non-finite number {spelled} in "), message
    assert entity in message and f"field {where}" in message, (field, message)
    if field[0] == "entities":
        e = doc["entities"][field[1]]
        assert e["type"] in message and (not e.get("name") or repr(e["name"]) in message)


@pytest.fixture(scope="module")
def documents(deepcad_json_dir) -> dict[Path, dict]:
    """Real models that convert: together they hold lines, arcs, circles, one-sided,
    symmetric and two-sided extrusions."""
    docs = {}
    for path in sorted(deepcad_json_dir.glob("*.json"))[:40]:
        try:
            load_json(path).to_vector("release")
        except CADFormatError:
            continue
        docs[path] = json.loads(path.read_text())
    return docs


def test_the_models_hold_every_kind_of_numeric_field(documents):
    kinds = numeric_fields(documents)
    text = "\n".join(kinds)
    for must in ("extent_one/distance/value", "extent_two/distance/value",
                 "[Arc3D]/radius", "[Circle3D]/radius", "[Arc3D]/start_angle",
                 "[Arc3D]/end_angle", "[Circle3D]/center_point/x", "[Line3D]/start_point/y",
                 "[Arc3D]/reference_vector/y", "[Circle3D]/normal/z", "transform/origin/x",
                 "transform/z_axis/y",
                 "properties/bounding_box/min_point/x", "sequence/[ExtrudeFeature]/index"):
        assert must in text, must
    types = {c["type"] for d in documents.values() for e in d["entities"].values()
             if e["type"] == "Sketch" for p in e["profiles"].values() for lp in p["loops"]
             for c in lp["profile_curves"]}
    assert {"Line3D", "Arc3D", "Circle3D"} <= types


def test_non_finite_numbers_in_every_kind_of_field_are_refused(documents, tmp_path):
    kinds = numeric_fields(documents)
    assert len(kinds) > 50
    for kind, (source, field) in kinds.items():
        doc = documents[source]
        for spelled, value in NON_FINITE.items():
            bad = tmp_path / f"{source.stem}.json"
            bad.write_text(json.dumps(with_value(doc, field, value)))   # NaN, Infinity
            assert spelled in bad.read_text()
            with pytest.raises(CADFormatError) as info:
                load_json(bad)
            assert_names_file_entity_field(info.value, bad, doc, field, spelled)
            # the same through the API on a parsed document
            with pytest.raises(CADFormatError, match="non-finite number"):
                parse_json(with_value(doc, field, value), "doc")


def test_other_ways_a_number_is_not_finite(documents):
    source, doc = next(iter(documents.items()))
    kinds = numeric_fields({source: doc})
    _, field = next(v for k, v in kinds.items() if k.endswith("extent_one/distance/value"))
    huge = with_value(doc, field, 10 ** 400)              # an integer no float holds
    with pytest.raises(CADFormatError, match=r"non-finite number an integer of 401 digits"):
        parse_json(huge, "doc")
    as_text = with_value(doc, field, "nan")               # a string that float() reads as NaN
    with pytest.raises(CADFormatError, match=r"doc: non-finite number NaN in "
                                             r"extent_one\.distance\.value"):
        parse_json(as_text, "doc")
    check_finite_numbers(doc, "doc")                      # the real document: nothing to say
    assert np.isfinite(parse_json(doc, "doc").to_vector("release")).all()


def test_convert_reports_the_file_and_goes_on(documents, tmp_path):
    """task=convert (the real CLI) on a folder of good models and one with NaN in an
    extent: the good ones convert, the bad one is skipped and named with its entity and field
    in the report."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    source = tmp_path / "src" / "0001"
    source.mkdir(parents=True)
    paths = list(documents)[:3]
    for path in paths:
        (source / path.name).write_text(path.read_text())
    doc = documents[paths[0]]
    kinds = numeric_fields({paths[0]: doc})
    _, field = next(v for k, v in kinds.items() if k.endswith("extent_one/distance/value"))
    (source / paths[0].name).write_text(json.dumps(with_value(doc, field, float("-inf"))))
    out = tmp_path / "out"
    env = {**os.environ, "DEEPCAD_ROOT": str(root)}
    proc = subprocess.run([sys.executable, "-m", "deepcad_lit", "task=convert",
                           f"source={tmp_path / 'src'}", f"out={out}", "workers=1",
                           "progress=false", f"hydra.run.dir={tmp_path / 'hydra'}"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["converted"] == len(paths) - 1
    group = report["skipped_by_reason"]["non-finite number"]
    bad_id = f"0001/{paths[0].stem}"
    assert group["ids"] == [bad_id]
    reason = report["reasons"][bad_id]
    assert reason.startswith("non-finite number -Infinity in ExtrudeFeature "), reason
    assert f"(entity {field[1]})" in reason and "field extent_one.distance.value" in reason
    assert not (out / "cad_vec" / f"{bad_id}.h5").exists()
    assert "non-finite number" in proc.stdout + proc.stderr        # the log names it too
