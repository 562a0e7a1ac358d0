"""The DeepCAD (Onshape) JSON reader (format.md section 2).

:func:`load_json` gives the model in its own units, its loops and profiles in canonical order,
each extrusion of n profiles split into n sketch-extrude pairs (the 2nd..nth of a new body
become joins). Every problem is a CADFormatError naming the file and the reason; a number that
is NaN or infinite anywhere in the document (JSON's ``NaN``, ``Infinity``, ``-Infinity``, or a
literal too large for a float) is one, naming the entity and the field
(:func:`check_finite_numbers`).
"""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Any

import numpy as np

from . import macro as M
from .curves import Arc, Circle, Curve, Line, canonical_loop, canonical_profile, Profile
from .errors import CADError, CADFormatError
from .plane import SketchPlane
from .sequence import CADSequence, Extrude


# --- numbers --------------------------------------------------------------------------

def _json_number(value: float) -> str:
    """A non-finite float as JSON writes it: NaN, Infinity, -Infinity."""
    if math.isnan(value):
        return "NaN"
    return "Infinity" if value > 0 else "-Infinity"


def _non_finite(value: Any) -> str | None:
    """How a JSON value is a number that is not finite (its JSON spelling), else None.
    Integers too large for a float count: every reader turns them into one."""
    if isinstance(value, bool):
        return None
    if isinstance(value, float):
        return None if math.isfinite(value) else _json_number(value)
    if isinstance(value, int) and abs(value) > sys.float_info.max:
        return f"an integer of {len(str(abs(value)))} digits (infinite as a float)"
    return None


def _entity_label(entity_id: str, entity: Any) -> str:
    """``Sketch 'Sketch 1' (entity FZ3...)``, as much of it as the entity says."""
    if not isinstance(entity, dict):
        return f"entity {entity_id}"
    kind, name = entity.get("type", "entity"), entity.get("name")
    return f"{kind} {name!r} (entity {entity_id})" if name else f"{kind} (entity {entity_id})"


def _field(path: list, kinds: list) -> str:
    """``profiles.JGR.loops[0].profile_curves[2].radius`` of the keys and indices in
    ``path``, with the type of the innermost typed object on the way (``(Arc3D)``)."""
    text = ""
    for key in path:
        text += f"[{key}]" if isinstance(key, int) else (f".{key}" if text else str(key))
    return text + (f" ({kinds[-1]})" if kinds else "")


def _any_non_finite(data: Any) -> bool:
    """Whether any number in ``data`` is one :func:`_non_finite` names (the quick scan,
    without the path that the message needs)."""
    todo = [data]
    while todo:
        value = todo.pop()
        if isinstance(value, dict):
            todo.extend(value.values())
        elif isinstance(value, list):
            todo.extend(value)
        elif isinstance(value, float):
            if not math.isfinite(value):
                return True
        elif isinstance(value, int) and _non_finite(value) is not None:
            return True
    return False


def check_finite_numbers(data: Any, name: str | None = None) -> None:
    """A CADFormatError for the first number of a parsed JSON document (DeepCAD or Fusion
    360) that is NaN or infinite, naming the file (``name``), the entity (its type, name and
    id, for numbers under ``entities``; else the top-level key) and the field (its path in
    the entity), e.g. ``non-finite number NaN in Sketch 'Sketch 1' (entity FZ3...), field
    profiles.JGR.loops[0].profile_curves[2].radius (Arc3D)``."""
    def walk(value: Any, path: list, kinds: list, where: str) -> None:
        if isinstance(value, dict):
            kind = value.get("type")
            inner = kinds + [kind] if isinstance(kind, str) and path else kinds
            for key, item in value.items():
                walk(item, path + [key], inner, where)
        elif isinstance(value, list):
            for i, item in enumerate(value):
                walk(item, path + [i], kinds, where)
        else:
            bad = _non_finite(value)
            if bad is not None:
                raise CADFormatError(f"non-finite number {bad} in {where}, field "
                                     f"{_field(path, kinds)}", name)

    if not isinstance(data, dict) or not _any_non_finite(data):
        return
    for key, value in data.items():          # there is one: find the first, with its path
        if key == "entities" and isinstance(value, dict):
            for entity_id, entity in value.items():
                walk(entity, [], [], _entity_label(str(entity_id), entity))
        else:
            walk(value, [key], [], "the document")


def number(value: Any, what: str) -> float:
    """``float(value)``, which must be finite: a CADFormatError naming ``what`` where it is
    not (a string such as ``"nan"`` passes :func:`check_finite_numbers`)."""
    x = float(value)
    if not math.isfinite(x):
        raise CADFormatError(f"non-finite number {_json_number(x)} in {what}")
    return x


def parse_point(d: dict, keys: str = "xyz") -> np.ndarray:
    """A JSON point {x, y, z} as an array of the named coordinates (finite)."""
    return np.array([number(d[k], f"coordinate {k}") for k in keys], dtype=np.float64)


def _arc(c: dict) -> Arc:
    start, end, center = parse_point(c["start_point"], "xy"), parse_point(c["end_point"], "xy"), parse_point(c["center_point"], "xy")
    radius = number(c["radius"], "radius")
    a0, a1 = number(c["start_angle"], "start_angle"), number(c["end_angle"], "end_angle")
    sweep = abs(a1 - a0)
    if not (radius > 0 and 0 < sweep < 2 * math.pi + 1e-9):
        raise CADFormatError(f"arc {c.get('curve')} with radius {radius}, sweep {sweep}")
    # The angles run from reference_vector about the normal; start_point/end_point need not
    # be the angle-order ends, so the sense of start -> end comes from the arc's mid point.
    # The angles run counter-clockwise in the sketch's own frame from reference_vector: all
    # 8,125 arcs of cad_json/0001 put start and end there. ``normal`` is in world coordinates
    # (it is +/- the sketch's z axis), so it says nothing about the sense in the sketch frame.
    ref = parse_point(c["reference_vector"], "xy")
    mid_angle = (a0 + a1) / 2
    cm, sm = math.cos(mid_angle), math.sin(mid_angle)
    mid = center + radius * np.array([cm * ref[0] - sm * ref[1], sm * ref[0] + cm * ref[1]]) / np.hypot(*ref)
    turn = (mid[0] - start[0]) * (end[1] - mid[1]) - (mid[1] - start[1]) * (end[0] - mid[0])
    return Arc(start, end, center, radius, min(sweep, 2 * math.pi), bool(turn > 0))


def _curve(c: dict) -> Curve:
    kind = c.get("type")
    if kind == "Line3D":
        return Line(parse_point(c["start_point"], "xy"), parse_point(c["end_point"], "xy"))
    if kind == "Arc3D":
        return _arc(c)
    if kind == "Circle3D":
        radius = number(c["radius"], "radius")
        if not radius > 0:
            raise CADFormatError(f"circle {c.get('curve')} of radius {radius}")
        return Circle(parse_point(c["center_point"], "xy"), radius)
    raise CADFormatError(f"unsupported curve type {kind!r}")


def parse_profile(d: dict) -> Profile:
    """A JSON profile {loops: [{profile_curves}]} in canonical order (format.md section 3 step 1)."""
    loops = d["loops"]
    if not loops:
        raise CADFormatError("profile without loops")
    out = []
    for lp in loops:
        curves = [_curve(c) for c in lp["profile_curves"]]
        if not curves:
            raise CADFormatError("loop without curves")
        out.append(canonical_loop(curves))
    return canonical_profile(out)


def parse_plane(t: dict) -> SketchPlane:
    """A JSON sketch transform {origin, x_axis, y_axis, z_axis} as a SketchPlane."""
    return SketchPlane(parse_point(t["origin"]), parse_point(t["x_axis"]), parse_point(t["y_axis"]), parse_point(t["z_axis"]))


def _extrudes(data: dict, ext: dict) -> list[Extrude]:
    entities = data["entities"]
    start = ext.get("start_extent", {}).get("type", "ProfilePlaneStartDefinition")
    if start != "ProfilePlaneStartDefinition":
        raise CADFormatError(f"unsupported start extent {start!r}")
    op_name, type_name = ext["operation"], ext["extent_type"]
    if op_name not in M.EXTRUDE_OPERATIONS:
        raise CADFormatError(f"unsupported operation {op_name!r}")
    if type_name not in M.EXTENT_TYPES:
        raise CADFormatError(f"unsupported extent type {type_name!r}")
    operation, extent_type = M.EXTRUDE_OPERATIONS.index(op_name), M.EXTENT_TYPES.index(type_name)
    e1 = number(ext["extent_one"]["distance"]["value"], "extent_one.distance.value")
    e2 = (number(ext["extent_two"]["distance"]["value"], "extent_two.distance.value")
          if extent_type == M.TWO_SIDED else 0.0)
    refs = ext["profiles"]      # an extrusion of no profile adds nothing (as in the release)
    out = []
    for k, ref in enumerate(refs):
        sketch = entities[ref["sketch"]]
        profile = parse_profile(sketch["profiles"][ref["profile"]])
        op = M.JOIN if (operation == M.NEW_BODY and k > 0) else operation
        out.append(Extrude(profile, parse_plane(sketch["transform"]), profile.bbox_size(), e1, e2, op, extent_type))
    return out


def parse_json(data: dict[str, Any], name: str | None = None) -> CADSequence:
    """A DeepCAD JSON document (already parsed) as a CADSequence in model units."""
    try:
        check_finite_numbers(data)
        extrudes: list[Extrude] = []
        for item in data["sequence"]:
            if item["type"] == "ExtrudeFeature":
                extrudes.extend(_extrudes(data, data["entities"][item["entity"]]))
            elif item["type"] != "Sketch":
                raise CADFormatError(f"unsupported feature {item['type']!r}")
        if not extrudes:
            raise CADFormatError("no extrusion")
        box = data["properties"]["bounding_box"]
        bbox = np.stack([parse_point(box["min_point"]), parse_point(box["max_point"])])
    except CADError as e:
        raise e.with_source(name) if name else e
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        what = f"missing key {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise CADFormatError(f"malformed JSON ({what})", name) from e
    return CADSequence(extrudes, bbox, False, name)


def read_json_document(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON object in ``path``; a CADFormatError naming the file where there is none."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CADFormatError(f"cannot read JSON ({e})", path) from e
    if not isinstance(data, dict):
        raise CADFormatError("top level is not an object", path)
    return data


def load_json(path: str | os.PathLike) -> CADSequence:
    """Read a DeepCAD JSON file (format.md section 2) as a CADSequence in its own units."""
    return parse_json(read_json_document(path), os.fspath(path))
