"""The Fusion 360 Gallery reader: reconstruction-format JSON (Willis et al. 2021) -> CADSequence.

The reconstruction subset stores a design as ``timeline`` (ordered ``{index, entity}``),
``entities`` (uuid -> ``Sketch`` or ``ExtrudeFeature``) and ``properties.bounding_box``; a
``sequence`` of per-curve steps may be there too (not needed here). A sketch has ``points``,
``curves`` (SketchLine, SketchArc, ... referencing points by uuid), ``profiles`` (uuid ->
``loops`` of ``profile_curves``: Line3D / Arc3D / Circle3D ... with explicit geometry in the
sketch's local frame, each naming its sketch ``curve``) and ``transform`` (the sketch plane
in world space). The profile curves use the same schema as the DeepCAD (Onshape) JSON, so
they are parsed and canonicalised by the same code (``json_io``'s curve/profile/plane
readers, ``curves.canonical_loop`` / ``canonical_profile``).

What is read, into the project's sequence model (model units: Fusion's cm; the vector
encoding normalises by the bounding box, so units do not matter downstream):

- extrusions in timeline order; one of n profiles becomes n sketch-extrude pairs, the
  2nd..nth of a new body joins (as ``load_json`` does);
- operations new body / join / cut / intersect; extent types one-sided, symmetric,
  two-sided, each a ``DistanceExtentDefinition`` without taper, starting on the profile
  plane. Fusion's symmetric distance is per side unless ``is_full_length``; it is stored as
  the project's symmetric extent, the depth on each side (``solid.extent_range``).
  Two-sided: ``extent_two`` against the normal, as the project's ``extent_two``;
- the bounding box from ``properties.bounding_box`` (Fusion's own, of the final design);
  where the file has none, from the solid the sequence builds (``build_solid``).

Anything else is a CADFormatError naming the file and the reason: other features
(``NewComponentFeatureOperation`` too), other curve types, taper angles, other extent
definitions (to an entity, through all), start extents off the profile plane, and sketches
that do not hold together (a curve naming a point its sketch lacks, a profile curve naming a
curve the sketch lacks -- ``SingleSketchExtrude_Invalid.json`` is such a file), and a number
anywhere in the file that is NaN or infinite (naming the entity and the field, as
``json_io.check_finite_numbers`` does for both kinds of JSON).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from . import macro as M
from .errors import CADError, CADFormatError
from .json_io import (check_finite_numbers, number, parse_json, parse_plane,   # shared with
                      parse_point, parse_profile, read_json_document)     # the DeepCAD reader
from .sequence import CADSequence, Extrude

DISTANCE_EXTENT = "DistanceExtentDefinition"
SYMMETRIC_EXTENT = "SymmetricExtentDefinition"    # Fusion's API name, accepted for symmetric
PROFILE_PLANE_START = "ProfilePlaneStartDefinition"
# A taper angle (radians) below this is none: the data writes 0.0 for untapered extrusions.
TAPER_TOL = 1e-9
_POINT_KEYS = ("start_point", "end_point", "center_point")


def _label(entity: dict, uuid: str) -> str:
    return f"{entity.get('type', 'entity')} {entity.get('name', uuid)!r}"


def _check_sketch(sketch: dict, uuid: str) -> None:
    """The sketch holds together: every point its curves name, every curve its profiles name."""
    label = _label(sketch, uuid)
    points = sketch.get("points", {})
    curves = sketch.get("curves", {})
    for curve_id, curve in curves.items():
        for key in _POINT_KEYS:
            ref = curve.get(key)
            if isinstance(ref, str) and ref not in points:
                raise CADFormatError(f"{label}: {curve.get('type', 'curve')} {curve_id} names "
                                     f"{key} {ref}, which the sketch's points lack")
    if "transform" not in sketch:
        raise CADFormatError(f"{label}: no transform (sketch plane)")
    for profile_id, profile in sketch.get("profiles", {}).items():
        for loop in profile.get("loops", []):
            for pc in loop.get("profile_curves", []):
                ref = pc.get("curve")
                if curves and isinstance(ref, str) and ref not in curves:
                    raise CADFormatError(f"{label}: profile {profile_id} names curve {ref}, "
                                         "which the sketch's curves lack")


def _distance(extent: dict | None, which: str, label: str,
              kinds: tuple[str, ...] = (DISTANCE_EXTENT,)) -> float:
    """The distance (model units) of a distance extent without taper."""
    if not isinstance(extent, dict):
        raise CADFormatError(f"{label}: no {which}")
    kind = extent.get("type", DISTANCE_EXTENT)
    if kind not in kinds:
        raise CADFormatError(f"{label}: unsupported {which} definition {kind!r}")
    taper = number(extent.get("taper_angle", {}).get("value", 0.0), f"{label}: {which} taper")
    if abs(taper) > TAPER_TOL:
        raise CADFormatError(f"{label}: {which} has taper angle {taper:.6g} rad")
    return number(extent["distance"]["value"], f"{label}: {which} distance")


def _symmetric_extent(extent: dict, label: str) -> float:
    """Fusion's symmetric distance as the project's symmetric extent_one: the depth on each
    side of the plane (as the DeepCAD data has it, see ``solid.extent_range``). Fusion's
    distance is the whole depth when ``is_full_length``, else the depth on each side."""
    d = abs(_distance(extent, "extent_one", label, (DISTANCE_EXTENT, SYMMETRIC_EXTENT)))
    if "is_full_length" not in extent:
        raise CADFormatError(f"{label}: symmetric extent without is_full_length")
    return d / 2 if bool(extent["is_full_length"]) else d


def _extrudes(entities: dict, ext: dict, uuid: str, checked: set[str]) -> list[Extrude]:
    label = _label(ext, uuid)
    start = ext.get("start_extent", {}).get("type", PROFILE_PLANE_START)
    if start != PROFILE_PLANE_START:
        raise CADFormatError(f"{label}: unsupported start extent {start!r}")
    op_name, type_name = ext.get("operation"), ext.get("extent_type")
    if op_name not in M.EXTRUDE_OPERATIONS:
        raise CADFormatError(f"{label}: unsupported operation {op_name!r}")
    if type_name not in M.EXTENT_TYPES:
        raise CADFormatError(f"{label}: unsupported extent type {type_name!r}")
    operation, extent_type = M.EXTRUDE_OPERATIONS.index(op_name), M.EXTENT_TYPES.index(type_name)
    e2 = 0.0
    if extent_type == M.SYMMETRIC:
        e1 = _symmetric_extent(ext["extent_one"], label)
    else:
        e1 = _distance(ext.get("extent_one"), "extent_one", label)
        if extent_type == M.TWO_SIDED:
            e2 = _distance(ext.get("extent_two"), "extent_two", label)
    out = []
    for k, ref in enumerate(ext.get("profiles", [])):    # no profile: adds nothing (as load_json)
        sketch_id, profile_id = ref["sketch"], ref["profile"]
        sketch = entities.get(sketch_id)
        if not isinstance(sketch, dict) or sketch.get("type") != "Sketch":
            raise CADFormatError(f"{label}: names sketch {sketch_id}, which is not in the file")
        if sketch_id not in checked:
            _check_sketch(sketch, sketch_id)
            checked.add(sketch_id)
        profiles = sketch.get("profiles", {})
        if profile_id not in profiles:
            raise CADFormatError(f"{label}: names profile {profile_id}, which "
                                 f"{_label(sketch, sketch_id)} lacks")
        try:
            profile = parse_profile(profiles[profile_id])
        except CADFormatError as e:
            raise CADFormatError(f"{_label(sketch, sketch_id)} profile {profile_id}: {e.reason}") from e
        op = M.JOIN if (operation == M.NEW_BODY and k > 0) else operation
        out.append(Extrude(profile, parse_plane(sketch["transform"]), profile.bbox_size(),
                           e1, e2, op, extent_type))
    return out


def _timeline(data: dict) -> list[str]:
    """Entity uuids in design order: ``timeline`` by index, else the ``sequence``'s."""
    if isinstance(data.get("timeline"), list) and data["timeline"]:
        items = sorted(data["timeline"], key=lambda t: int(t["index"]))
        return [t["entity"] for t in items]
    if isinstance(data.get("sequence"), list):
        order: list[str] = []
        for item in sorted(data["sequence"], key=lambda t: int(t["index"])):
            if item["entity"] not in order:
                order.append(item["entity"])
        return order
    raise CADFormatError("neither timeline nor sequence")


def _bbox(data: dict) -> np.ndarray | None:
    box = data.get("properties", {}).get("bounding_box")
    if not box:
        return None
    return np.stack([parse_point(box["min_point"]), parse_point(box["max_point"])])


def _solid_bbox(seq: CADSequence) -> np.ndarray:
    from .solid import build_solid      # the kernel only where the file has no box
    box = build_solid(seq).bounding_box()
    return np.array([[box.min.X, box.min.Y, box.min.Z], [box.max.X, box.max.Y, box.max.Z]])


def parse_fusion360(data: dict[str, Any], name: str | None = None) -> CADSequence:
    """A Fusion 360 Gallery reconstruction document (already parsed) as a CADSequence in
    model units (cm). Raises CADFormatError (naming ``name``) for what is not supported,
    InvalidSolidError where the box must come from a solid that does not build."""
    try:
        if not isinstance(data, dict):
            raise CADFormatError("top level is not an object")
        check_finite_numbers(data)
        entities = data["entities"]
        extrudes: list[Extrude] = []
        checked: set[str] = set()
        for uuid in _timeline(data):
            if uuid not in entities:
                raise CADFormatError(f"timeline names entity {uuid}, which is not in the file")
            entity = entities[uuid]
            kind = entity.get("type")
            if kind == "ExtrudeFeature":
                extrudes.extend(_extrudes(entities, entity, uuid, checked))
            elif kind != "Sketch":      # a sketch counts where an extrusion uses it
                raise CADFormatError(f"unsupported feature {kind!r} ({entity.get('name', uuid)})")
        if not extrudes:
            raise CADFormatError("no extrusion")
        seq = CADSequence(extrudes, _bbox(data), False, name)
        if seq.bbox is None:
            seq.bbox = _solid_bbox(seq)
    except CADError as e:
        raise e.with_source(name) if name else e
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        what = f"missing key {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise CADFormatError(f"malformed Fusion 360 JSON ({what})", name) from e
    return seq


def load_fusion360_json(path: str | os.PathLike) -> CADSequence:
    """Read a Fusion 360 Gallery reconstruction JSON file as a CADSequence in model units."""
    return parse_fusion360(read_json_document(path), os.fspath(path))


# --- either kind of JSON --------------------------------------------------------------

def is_fusion360(data: Any) -> bool:
    """Whether a parsed JSON document is a Fusion 360 Gallery reconstruction file (its top
    level has a ``timeline``; DeepCAD's Onshape files have none)."""
    return isinstance(data, dict) and "timeline" in data


def is_fusion360_file(path: str | os.PathLike) -> bool:
    """:func:`is_fusion360` of a file; False where it cannot be read (the reader that
    loads it later says why)."""
    try:
        return is_fusion360(read_json_document(path))
    except CADFormatError:
        return False


def load_cad_json(path: str | os.PathLike) -> CADSequence:
    """A DeepCAD or a Fusion 360 Gallery JSON file, whichever it is, as a CADSequence in
    model units. Raises CADFormatError naming the file."""
    data = read_json_document(path)
    if is_fusion360(data):
        return parse_fusion360(data, os.fspath(path))
    return parse_json(data, os.fspath(path))


def build_and_sample_json(item: Any, n_points: int = 2000, seed: int = 0) -> np.ndarray:
    """The cloud job of ``cad.workers.sample_clouds`` for ground truths that may be Fusion
    360 files: a ``.json`` path is read by :func:`load_cad_json` and normalised (scaled by
    ``normalization_scale()``, no centring, as the vectors are), then built and sampled;
    every other item goes to ``workers.build_and_sample``. (n_points, 3) float32."""
    from .workers import build_and_sample
    if isinstance(item, (str, os.PathLike)) and os.fspath(item).endswith(".json"):
        from .points import sample_points
        from .solid import build_solid
        path = os.fspath(item)
        solid = build_solid(load_cad_json(path).normalize(), path)
        return np.asarray(sample_points(solid, n_points, seed), dtype=np.float32)
    return build_and_sample(item, n_points, seed)
