"""One model: a part drawn feature by feature, written as JSON, checked by building its
solid, drawn again from the same generator until it passes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.errors import CADError, InvalidSolidError
from deepcad_lit.cad.json_io import parse_json
from deepcad_lit.cad.sequence import CADSequence
from deepcad_lit.cad.solid import build_solid

from .additive import boss_on_cap, boss_on_side, flange, rib_across
from .base import base
from .distributions import (MAX_TRIES, N_EXTRUDE_PROBS, P_CHILD_CUT, P_CHILD_JOIN, P_INTERSECT,
                            P_NEW_BODY_OP)
from .document import _box_json, _document
from .part import _Part
from .sketch import _pick
from .subtractive import cut_across, cut_in_cap, cut_in_side, cut_through_plane, intersect_across


def _draw_part(rng: np.random.Generator) -> _Part:
    part = _Part(rng)
    base(part)
    target = int(rng.choice(list(N_EXTRUDE_PROBS), p=np.array(list(N_EXTRUDE_PROBS.values())) /
                            sum(N_EXTRUDE_PROBS.values())))
    attempts = 0
    while part.pairs < target and attempts < 40:
        attempts += 1
        left = target - part.pairs
        r = rng.random()
        if r < P_CHILD_JOIN:
            op = M.NEW_BODY if rng.random() < P_NEW_BODY_OP else M.JOIN
            maker = _pick(rng, {"cap": 0.67, "side": 0.14, "rib": 0.05, "flange": 0.14})
            got = {"cap": boss_on_cap, "side": boss_on_side, "rib": rib_across,
                   "flange": flange}[maker](part, op)
        elif r < P_CHILD_JOIN + P_CHILD_CUT:
            maker = _pick(rng, {"cap": 0.6, "side": 0.16, "across": 0.06, "through": 0.18})
            got = {"cap": cut_in_cap, "side": cut_in_side, "across": cut_across,
                   "through": cut_through_plane}[maker](part, left)
        else:
            continue
        if got is None:
            continue
        feat, prism = got
        if not part.fits(feat):
            continue
        part.add(feat, prism)
    if rng.random() < P_INTERSECT and part.pairs < M.MAX_N_EXT:
        got = intersect_across(part)
        if got is not None and part.fits(got[0]):
            part.add(got[0])
    return part


def sample_model(rng: np.random.Generator) -> dict:
    """One draw of the generator, unchecked: a DeepCAD JSON document whose bounding box is the
    analytic union of its additive extrusions' boxes (the solid's box only for purely additive
    models on axis-aligned planes; :func:`finalize_model` writes the true one)."""
    part = _draw_part(rng)
    for k, feat in enumerate(part.features):
        if k > 0 and rng.random() < 0.04:     # now and then sketched from the other side
            part.features[k] = feat.flipped()
    return _document(part.features, part.analytic_box())


def finalize_model(doc: dict, name: str | None = None) -> CADSequence:
    """Check a drawn model and give it its true bounding box, in place.

    The model must parse, build one valid solid (:func:`build_solid`, in model units; every
    extrusion sweeping volume; one connected piece) and convert to a vector within the
    format's limits. ``properties.bounding_box`` becomes the solid's box (OpenCascade's
    optimal box: exact for models without intersection curves, else out by at most the
    kernel's tolerance, 1e-7 model units). Returns the parsed sequence (with that box).
    Raises CADFormatError or InvalidSolidError (naming ``name``) otherwise.
    """
    seq = parse_json(doc, name)
    part = build_solid(seq, name)
    if getattr(part, "skipped_extrusions", 0):
        # the builder passes over extrusions that sweep nothing; a generated one must not
        raise InvalidSolidError(f"degenerate extrusion: {part.skipped_extrusions} sweep no volume", name)
    if len(part.solids()) != 1:
        # a part is one piece (a cut that frees a core, a boss left floating: draw again)
        raise InvalidSolidError(f"disconnected: {len(part.solids())} solids", name)
    bb = part.bounding_box(optimal=True)
    box = np.array([[bb.min.X, bb.min.Y, bb.min.Z], [bb.max.X, bb.max.Y, bb.max.Z]], float)
    if not np.all(np.isfinite(box)) or not np.max(np.abs(box)) > 0:
        raise InvalidSolidError(f"degenerate bounding box {box.tolist()}", name)
    doc["properties"]["bounding_box"] = _box_json(box)
    seq.bbox = box
    seq.to_vector("release")          # within the limits, or CADFormatError
    return seq


@dataclass
class Draw:
    """The outcome of :func:`draw_model`: the document, the draws it took, why the others failed."""

    doc: dict
    tries: int
    rejected: list[str]


def draw_model(rng: np.random.Generator, max_tries: int = MAX_TRIES, name: str | None = None) -> Draw:
    """Draw until a model passes :func:`finalize_model` (at most ``max_tries`` draws)."""
    rejected: list[str] = []
    for tries in range(1, max_tries + 1):
        doc = sample_model(rng)
        try:
            finalize_model(doc, name)
        except CADError as e:
            rejected.append(e.reason)
            continue
        return Draw(doc, tries, rejected)
    raise InvalidSolidError(f"no valid model in {max_tries} draws (last: {rejected[-1]})", name)


def generate_model(rng: np.random.Generator) -> dict:
    """One procedural CAD model as a DeepCAD JSON document (checked; see the module docstring).

    Deterministic in ``rng``'s state. Raises InvalidSolidError if :data:`MAX_TRIES` draws in a
    row fail (never seen in practice).
    """
    return draw_model(rng).doc


def model_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of model ``index`` of the dataset of ``seed``: independent of the others."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def model_id(index: int) -> str:
    """``"XXXX/ID"``: the release's layout, ID eight digits, XXXX its first four."""
    ident = f"{index:08d}"
    return f"{ident[:4]}/{ident}"
