"""A drawn part as a DeepCAD JSON document (Onshape's schema, as the release's files are)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.curves import Circle, Line

from .part import Feature
from .sketch import Curve


def _xyz(v) -> dict[str, float]:
    v = np.asarray(v, float)
    if v.shape[0] == 2:
        v = np.array([v[0], v[1], 0.0])
    return {"x": _num(v[0]), "y": _num(v[1]), "z": _num(v[2])}


def _num(x: float) -> float:
    # 12 decimals: metres to the picometre; removes float noise, keeps loops closed.
    return round(float(x), 12) + 0.0


def _axis(v) -> dict[str, float]:
    v = np.asarray(v, float)
    return {"x": float(v[0]) + 0.0, "y": float(v[1]) + 0.0, "z": float(v[2]) + 0.0}


def _curve_json(c: Curve, cid: str) -> dict:
    if isinstance(c, Line):
        return {"type": "Line3D", "start_point": _xyz(c.start), "end_point": _xyz(c.end), "curve": cid}
    if isinstance(c, Circle):
        return {"type": "Circle3D", "center_point": _xyz(c.center), "radius": _num(c.radius),
                "normal": {"x": 0.0, "y": 0.0, "z": 1.0}, "curve": cid}
    # Onshape's arcs run counter-clockwise about the normal from reference_vector, over
    # [start_angle, end_angle]; the reader takes the sense of start_point -> end_point from
    # the arc's mid point, so start/end are written in the loop's order of travel.
    ccw_start = c.start if c.ccw else c.end
    ref = ccw_start - c.center
    ref = ref / np.hypot(*ref)
    return {"type": "Arc3D", "start_point": _xyz(c.start), "end_point": _xyz(c.end),
            "center_point": _xyz(c.center), "radius": _num(c.radius), "start_angle": 0.0,
            "end_angle": float(c.sweep), "normal": {"x": 0.0, "y": 0.0, "z": 1.0},
            "reference_vector": {"x": float(ref[0]), "y": float(ref[1]), "z": 0.0}, "curve": cid}


def _distance(value: float, role: str) -> dict:
    return {"type": "ModelParameter", "role": role, "name": "none", "value": _num(value)}


def _document(features: Sequence[Feature], box: np.ndarray) -> dict:
    entities: dict[str, Any] = {}
    sequence = []
    n_curves = 0
    for k, feat in enumerate(features):
        sketch_id, extrude_id = f"Fsketch{k:02d}", f"Fextrude{k:02d}"
        profiles = {}
        for j, region in enumerate(feat.regions):
            loops = []
            for li, loop in enumerate(region.loops):
                curves = []
                for c in loop:
                    curves.append(_curve_json(c, f"C{n_curves}"))
                    n_curves += 1
                loops.append({"is_outer": li == 0, "profile_curves": curves})
            profiles[f"P{k:02d}{j:02d}"] = {"loops": loops, "properties": {}}
        f = feat.frame
        entities[sketch_id] = {
            "type": "Sketch", "name": f"Sketch {k + 1}", "profiles": profiles, "reference_plane": {},
            "transform": {"origin": _xyz(f.origin), "x_axis": _axis(f.x), "y_axis": _axis(f.y), "z_axis": _axis(f.n)},
        }
        entities[extrude_id] = {
            "type": "ExtrudeFeature", "name": f"Extrude {k + 1}",
            "profiles": [{"profile": pid, "sketch": sketch_id} for pid in profiles],
            "operation": M.EXTRUDE_OPERATIONS[feat.operation],
            "extent_type": M.EXTENT_TYPES[feat.extent_type],
            "extent_one": {"type": "DistanceExtentDefinition", "distance": _distance(feat.e1, "AlongDistance"),
                           "taper_angle": _distance(0.0, "TaperAngle")},
            "extent_two": {"type": "DistanceExtentDefinition", "distance": _distance(feat.e2, "AgainstDistance"),
                           "taper_angle": _distance(0.0, "Side2TaperAngle")},
            "start_extent": {"type": "ProfilePlaneStartDefinition"},
        }
        sequence += [{"index": 2 * k, "type": "Sketch", "entity": sketch_id},
                     {"index": 2 * k + 1, "type": "ExtrudeFeature", "entity": extrude_id}]
    return {"entities": entities, "properties": {"bounding_box": _box_json(box)}, "sequence": sequence}


def _box_json(box: np.ndarray) -> dict:
    return {"type": "BoundingBox3D", "min_point": _axis(box[0]), "max_point": _axis(box[1])}
