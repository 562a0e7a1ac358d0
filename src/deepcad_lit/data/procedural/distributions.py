"""The generator's target distributions and knobs, shaped after the real data of
``cad_json/0001`` as measured with the project's converter (``benchmarks/procedural.py``
prints both side by side)."""

from __future__ import annotations

# Bump when the same seed starts giving different models: a dataset folder records it, and
# resuming a folder made by another version is refused rather than mixing the two.
GENERATOR_VERSION = 1

# --- target distributions (measured on cad_json/0001 with the project's converter) ------
# Sketch-extrude pairs per model (an extrusion of n profiles counts n), real data:
# 1: 61.0%, 2: 15.8, 3: 10.2, 4: 4.7, 5: 4.3, 6: 1.4, 7: 1.4, 8: 0.6, 9: 0.4, 10: 0.1.
# The targets drawn here sit a little above: a draw may stop short of its target when no
# feature fits the 60-row budget or the part offers no free face.
N_EXTRUDE_PROBS = {1: 0.61, 2: 0.15, 3: 0.095, 4: 0.05, 5: 0.045, 6: 0.017, 7: 0.017,
                   8: 0.008, 9: 0.005, 10: 0.003}
# Overall size: log10 of the part's largest half-extent in metres (real boxes: 5% 0.012,
# median 0.053, 95% 1.0 for max |corner|).
LOG10_SIZE_MEAN, LOG10_SIZE_STD, LOG10_SIZE_RANGE = -1.3, 0.5, (-2.0, 0.2)
# Base sketch plane: Onshape's Top, Front, Right and their opposites (real pairs: 54%, 29%,
# 10%, 4%, 2%, 1%); a few frames turned in their plane or fully oblique.
STANDARD_FRAMES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    # name: (x_axis, y_axis); z = x cross y
    "top": ((1, 0, 0), (0, 1, 0)),
    "front": ((1, 0, 0), (0, 0, 1)),
    "right": ((0, 1, 0), (0, 0, 1)),
    "back": ((-1, 0, 0), (0, 0, 1)),
    "bottom": ((1, 0, 0), (0, -1, 0)),
    "left": ((0, -1, 0), (0, 0, 1)),
}
BASE_FRAME_PROBS = {"top": 0.52, "front": 0.30, "right": 0.10, "back": 0.035, "bottom": 0.025,
                    "left": 0.02}
P_FRAME_TURNED = 0.04       # the base frame turned about its normal
P_FRAME_OBLIQUE = 0.02      # the base frame in a random orientation
# Extent types of the base (real pairs: one-sided 94%, symmetric 4.3%, two-sided 1.8%).
BASE_EXTENT_PROBS = (0.92, 0.05, 0.03)
P_NEGATIVE_BASE = 0.2       # a base extruded against its normal (real: 22% of e1 < 0)
# Operations of the features after the base (real: join 65%, cut 30%, new body 5%).
P_CHILD_JOIN, P_CHILD_CUT = 0.645, 0.355
P_NEW_BODY_OP = 0.045       # an additive feature written as a new body (fused all the same)
P_INTERSECT = 0.012         # a model that ends with an intersection
# Outer shapes of a profile, weighted toward the real Line/Arc/Circle mix (76/12/12% of
# curves; 37% of loops are circles).
SHAPE_PROBS = {"rect": 0.31, "circle": 0.18, "rounded_rect": 0.09, "chamfer_rect": 0.04,
               "polygon": 0.06, "slot": 0.05, "l_shape": 0.04, "t_shape": 0.025,
               "u_shape": 0.03, "cross": 0.02, "arch": 0.03, "d_shape": 0.03,
               "sector": 0.015, "star": 0.03, "rounded_l": 0.02}
P_BASE_HOLES = 0.30         # a base profile with inner loops (real: 22% of profiles)
P_CHILD_HOLES = 0.15
P_TOP_CAP = 0.75           # a feature on a prism's far cap rather than its near one
P_BELOW_SAME_FRAME = 0.7    # a feature below a prism sketched in its frame, extruded backwards
MAX_TRIES = 25              # draws per model before generate_model gives up

# Relative tolerances of the geometry checks (of a profile's size).
_EPS = 1e-9
