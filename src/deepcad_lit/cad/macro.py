"""The 60x17 command matrix: the one definition of the format.

Every other module derives its command indices, column positions, masks, limits and
quantisation ranges from the names here (``../shared/docs/format.md`` section 1 and 3).

A row is ``[command, x, y, alpha, f, r, theta, phi, gamma, p_x, p_y, p_z, s, e1, e2, b, u]``;
an unused parameter is ``PAD_VAL`` (-1).
"""

from __future__ import annotations

import numpy as np

# --- commands (the release's order, so its files load as they are) -------------------
LINE_IDX, ARC_IDX, CIRCLE_IDX, EOS_IDX, SOL_IDX, EXT_IDX = range(6)
COMMANDS: tuple[str, ...] = ("Line", "Arc", "Circle", "EOS", "SOL", "Ext")
N_COMMANDS = len(COMMANDS)
CURVE_COMMANDS = (LINE_IDX, ARC_IDX, CIRCLE_IDX)

# --- columns -------------------------------------------------------------------------
PARAM_NAMES: tuple[str, ...] = (
    "x", "y", "alpha", "f", "r",                      # sketch: curve parameters
    "theta", "phi", "gamma", "p_x", "p_y", "p_z",    # extrusion: sketch plane
    "s", "e1", "e2", "b", "u",                        # extrusion: scale, extent, boolean, type
)
N_ARGS = len(PARAM_NAMES)                 # 16 parameters per row
N_COLS = 1 + N_ARGS                       # 17 columns with the command
N_ARGS_SKETCH = 5                         # x, y, alpha, f, r
N_ARGS_PLANE = 6                          # theta, phi, gamma, p_x, p_y, p_z
N_ARGS_EXT = N_ARGS - N_ARGS_SKETCH       # 11
COL = {name: i + 1 for i, name in enumerate(PARAM_NAMES)}   # column of each parameter in a row
ARG = {name: i for i, name in enumerate(PARAM_NAMES)}       # its index among the 16 parameters
PAD_VAL = -1

# Which parameters each command uses: (N_COMMANDS, N_ARGS) bool.
_USED = {
    LINE_IDX: ("x", "y"),
    ARC_IDX: ("x", "y", "alpha", "f"),
    CIRCLE_IDX: ("x", "y", "r"),
    EOS_IDX: (),
    SOL_IDX: (),
    EXT_IDX: PARAM_NAMES[N_ARGS_SKETCH:],
}
CMD_ARGS_MASK = np.zeros((N_COMMANDS, N_ARGS), dtype=bool)
for _cmd, _names in _USED.items():
    CMD_ARGS_MASK[_cmd, [ARG[n] for n in _names]] = True

# Discrete parameters: scored by exact match, never by the eta tolerance.
DISCRETE_ARGS = tuple(ARG[n] for n in ("f", "b", "u"))
DISCRETE_MASK = np.zeros(N_ARGS, dtype=bool)
DISCRETE_MASK[list(DISCRETE_ARGS)] = True

# --- extrusion enums -----------------------------------------------------------------
EXTRUDE_OPERATIONS: tuple[str, ...] = (
    "NewBodyFeatureOperation", "JoinFeatureOperation",
    "CutFeatureOperation", "IntersectFeatureOperation",
)
NEW_BODY, JOIN, CUT, INTERSECT = range(4)
EXTENT_TYPES: tuple[str, ...] = (
    "OneSideFeatureExtentType", "SymmetricFeatureExtentType", "TwoSidesFeatureExtentType",
)
ONE_SIDED, SYMMETRIC, TWO_SIDED = range(3)

# --- limits used to filter the dataset (a model beyond them is dropped, not truncated) --
MAX_N_EXT = 10            # extrusions per model
MAX_N_LOOPS = 6           # loops per profile
MAX_N_CURVES = 15         # rows per loop, SOL included
MAX_TOTAL_LEN = 60        # rows in all (EOS included)

# --- normalisation and quantisation (256 levels) --------------------------------------
ARGS_DIM = 256                             # quantisation levels
ARGS_N_CLASSES = ARGS_DIM + 1              # +1: index 0 = unused, i.e. value shifted by +1
NORM_FACTOR = 0.75                         # margin of the model in the [-1, 1] cube
PROFILE_HALF = ARGS_DIM // 2 * NORM_FACTOR - 1   # 95 levels: sketch_size maps here
PROFILE_CENTER = ARGS_DIM // 2             # 128: the profile's start point sits here


def pad_vector(vec: np.ndarray, length: int = MAX_TOTAL_LEN) -> np.ndarray:
    """Pad an (N, 17) vector with EOS rows to (length, 17)."""
    vec = np.asarray(vec)
    if vec.shape[0] > length:
        raise ValueError(f"vector of {vec.shape[0]} rows is longer than {length}")
    pad = np.full((length - vec.shape[0], N_COLS), PAD_VAL, dtype=vec.dtype)
    pad[:, 0] = EOS_IDX
    return np.concatenate([vec, pad], axis=0)


def eos_row() -> np.ndarray:
    row = np.full(N_COLS, PAD_VAL, dtype=np.int64)
    row[0] = EOS_IDX
    return row
