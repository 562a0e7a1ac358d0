"""The built-in procedural dataset: seeded sketch-extrude models in the DeepCAD JSON schema.

A user who has downloaded nothing still gets data to train and test on. Each model is a
small mechanical part made the way a designer makes one in Onshape: a base sketch (plates,
discs, rounded rectangles, slots, polygons, L/T/U sections, arches, D-shapes, sectors, with
holes as inner loops) extruded one-sided, symmetric or two-sided, then bosses stacked on its
faces, pockets, through holes and hole patterns cut into them, cross holes and ribs through
them, flanges in their own plane, now and then an intersection; sketch planes are Onshape's
six standard planes and planes on the faces of earlier features (so on and off the world
axes), occasionally a rotated or fully oblique frame. Dimensions are in metres on a grid of
round values, like the real data.

The distributions (extrusions per model, loops per profile, the Line/Arc/Circle mix, plane
orientations, extent types, sizes) are shaped after the real data of ``cad_json/0001`` as
measured with the project's converter (``benchmarks/procedural.py`` prints both side by
side; see :data:`N_EXTRUDE_PROBS`).

Every model is checked before it is kept: it parses with :func:`deepcad_lit.cad.parse_json`,
converts with ``to_vector`` within the limits of :mod:`deepcad_lit.cad.macro`, and
:func:`deepcad_lit.cad.solid.build_solid` makes a valid solid of it, whose exact bounding box
becomes ``properties.bounding_box`` (the oracle that Onshape writes in the real files). A model
that fails is drawn again from the same generator (so a seed still fixes the result).

API:

- :func:`generate_model` ``(rng) -> dict``: one checked JSON document.
- :func:`sample_model` ``(rng) -> dict``: one unchecked draw (analytic box), and
  :func:`finalize_model` ``(doc) -> CADSequence``, which checks a draw and writes its box; the
  share of draws that pass is the generator's raw validity rate.
- :func:`generate_dataset` ``(out, n, seed=0, workers=None)``: ``out/cad_json/XXXX/ID.json``,
  ``out/cad_vec/XXXX/ID.h5`` (release encoding), ``out/train_val_test_split.json`` (90/5/5),
  parallel, atomic, resumable, the same files for a seed whatever the number of workers.
- :func:`vector_statistics`, :func:`reference_statistics`, :func:`format_comparison`: the
  statistics that the task and the benchmark print beside the real data's.

The modules, in the order they build on each other: ``distributions`` (the targets and
knobs), ``sketch`` (the helpers every feature shares: frames, loops, regions, the grid),
``profiles`` (the families of outer loops and holes), ``part`` (a part under construction,
its extrusions, prisms and faces), then one module per family of features: ``base`` (the
first extrusion), ``additive`` (bosses, ribs, flanges), ``subtractive`` (holes, pockets,
cross holes, through cuts, the intersection); ``document`` (the JSON), ``model`` (one drawn
and checked model), ``dataset`` (the files), ``statistics``. Names with a leading underscore
are this package's internals, shared between its modules; the names below are its API.
"""

from .dataset import ModelResult, generate_dataset, generate_one, split_ids
from .distributions import (BASE_EXTENT_PROBS, BASE_FRAME_PROBS, GENERATOR_VERSION,
                            LOG10_SIZE_MEAN, LOG10_SIZE_RANGE, LOG10_SIZE_STD, MAX_TRIES,
                            N_EXTRUDE_PROBS, P_BASE_HOLES, P_BELOW_SAME_FRAME, P_CHILD_CUT,
                            P_CHILD_HOLES, P_CHILD_JOIN, P_FRAME_OBLIQUE, P_FRAME_TURNED,
                            P_INTERSECT, P_NEGATIVE_BASE, P_NEW_BODY_OP, P_TOP_CAP, SHAPE_PROBS,
                            STANDARD_FRAMES)
from .model import (Draw, draw_model, finalize_model, generate_model, model_id, model_rng,
                    sample_model)
from .part import Feature, Prism, extent_semantics
from .sketch import Curve, Frame, Region
from .statistics import (SEQ_LEN_BINS, curve_shares, format_comparison, histograms,
                         reference_statistics, vector_statistics)

__all__ = [
    "generate_model", "sample_model", "finalize_model", "draw_model", "Draw", "model_rng",
    "model_id",
    "generate_dataset", "generate_one", "split_ids", "ModelResult", "extent_semantics",
    "vector_statistics", "reference_statistics", "histograms", "curve_shares", "format_comparison",
    "SEQ_LEN_BINS", "Frame", "Region", "Curve", "Feature", "Prism",
    "GENERATOR_VERSION", "N_EXTRUDE_PROBS", "LOG10_SIZE_MEAN", "LOG10_SIZE_STD", "LOG10_SIZE_RANGE",
    "STANDARD_FRAMES", "BASE_FRAME_PROBS", "P_FRAME_TURNED", "P_FRAME_OBLIQUE", "BASE_EXTENT_PROBS",
    "P_NEGATIVE_BASE", "P_CHILD_JOIN", "P_CHILD_CUT", "P_NEW_BODY_OP", "P_INTERSECT", "SHAPE_PROBS",
    "P_BASE_HOLES", "P_CHILD_HOLES", "P_TOP_CAP", "P_BELOW_SAME_FRAME", "MAX_TRIES",
]
