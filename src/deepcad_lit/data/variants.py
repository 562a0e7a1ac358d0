"""The command representations compared in the paper (section 4.1, supplement "Autoencoding
CAD models"): ``ours`` and the four alternatives, each a reversible map from the release's
(N, 17) vector.

A :class:`Representation` turns a release vector (N, 17) int (padding allowed) into its own
array (N, 1 + n_args) -- column 0 the command (the release's indices, unchanged), then its
``n_args`` parameters -- and back. ``decode`` gives a release vector again, so a network
trained on any representation is scored with the same metrics and built with the same kernel.

Common rules (every representation):

- ``encode`` expects a well-formed release vector: used parameters in 0..255, unused = -1.
- ``decode`` never changes the command column, reads only the parameters that each row's
  command uses (``cmd_args_mask``) and writes -1 to the others; it is written for network
  predictions too: a used parameter outside its range (-1 from an "unused" class, noise) is
  clipped into it, and rows need not form valid sketch-extrude pairs.
- Units: the quantised representations carry levels 0..255 (format.md section 3 step 5);
  ``regr`` carries floats in [-1, 1].

The variants (the loss figures are over the 1,409 release vectors of ../shared/data
cad_json/0001, converted with ``load_json(...).to_vector("release")``; see
``tests/test_data_variants.py``):

``ours``
    The release vector itself. Lossless (identity).

``rel`` (Alt-Rel)
    A curve's point (line/arc end point, circle centre) is stored relative to the point of
    the curve before it in the *profile*: within a loop its predecessor, for the first curve
    of a loop the previous loop's last curve (for a closed loop: that loop's start point; for
    a circle: its centre), for the profile's first curve the profile start (128, 128).
    Offsets are stored as ``(d + 128) mod 256``; decoding accumulates modulo 256. Since the
    absolute levels are in 0..255 this is exact: **lossless**. (Clipping ``d + 128`` to
    0..255 instead would lose 5 rows of 11,866 -- 5 of 1,409 vectors, offsets up to 169 --
    so the wrap-around was chosen.) alpha, f, r and the Ext row are unchanged.

``trans`` (Alt-Trans)
    n_args = 18: the release's 16 parameters, then ``s_x, s_y``. In the Ext row ``p_x, p_y,
    p_z`` is the sketch plane's origin (world frame) instead of the profile's start point,
    and ``s_x, s_y`` is the start point in the plane's (x, y) frame, both quantised on
    [-1, 1]. The release vector does not hold the true plane origin, so a canonical one is
    taken: the projection of the world origin onto the plane, ``o = (p . n) n``; then
    ``s = (p . x, p . y)`` (n, x, y from the row's dequantised angles, as the decoder uses
    them). Decoding gives ``p = o + s_x x + s_y y``, quantised. Plain rounding of (o, s)
    would change a p level in many Ext rows (two quantisations); instead ``encode`` picks,
    among the levels within one of the rounded ones (3^5 candidates), the one nearest the
    exact (o, s) whose decoding reproduces p exactly. Measured: every one of the 2,703 Ext
    rows finds one, so **lossless** on the real vectors; where none exists the rounded levels
    are kept (the test would show that loss).

``arcmid`` (Alt-ArcMid)
    An arc is (x, y, m_x, m_y): its end point and its mid point, levels; alpha and f are
    gone (``f`` is no longer a discrete parameter). The mid point is computed from the arc's
    start (the previous curve's end in its loop), end, sweep and direction; decoding
    recovers the sweep from the inscribed angle the three points make and the direction from
    their turn, then quantises the sweep again. The mid point is rounded to the lattice
    point, within ``snap`` (default 1) levels of plain rounding, that decodes to the arc's
    own direction and then to the nearest sweep level. **Lossy**, and inherently so: one
    level of the mid point moves the sweep of a chord c levels long by about 8 / c radians,
    i.e. ~80 / c sweep levels, and DeepCAD's fillets are often chords of a few levels.
    Measured on the 1,400 arcs of the real vectors (snap = 1): 893 arcs (64%) come back
    with another alpha, 416 (30%) off by 3 levels or more (the ACC_param tolerance), max
    241 (arcs whose chord quantised to under one level); no direction flips; 286 of 1,409
    vectors (all of them among the 349 with arcs) change. Arcs with chords of 64 levels or
    more are never off by more than 2 levels, chords under 16 levels mostly are. Plain
    rounding (snap = 0) is worse: 1,059 arcs changed, 575 by >= 3, 20 direction flips.
    So a perfect Alt-ArcMid network scores below 100% ACC_param on the release vector.

``regr`` (Alt-Regr)
    No quantisation: a float32 array. Continuous parameters are their bin values normalised
    to [-1, 1]: ``v = q / 128 - 1`` (every continuous range is a linear map of the 256
    levels, so one formula serves all); the discrete ones (f, b, u) and the command keep
    their integer values. Unused parameters are -1.0 -- indistinguishable from a continuous
    value of -1.0 (level 0), so consumers must use ``cmd_args_mask[command]``, never the
    value, to know what is used (a regression loss masks unused ones out). ``quantized`` is
    False; decoding quantises back (``round((v + 1) * 128)``, clipped). **Lossless.**

Everything here is numpy; the torch side (datasets, losses) reads ``n_args``,
``cmd_args_mask``, ``discrete_args`` and ``quantized``.
"""

from __future__ import annotations

import math

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.curves import Arc
from deepcad_lit.cad.errors import CADFormatError
from deepcad_lit.cad.plane import axes_from_angles
from deepcad_lit.cad.sequence import (dequantize_angle, dequantize_sweep, dequantize_unit,
                                      quantize_sweep, quantize_unit)

LEVELS = M.ARGS_DIM                        # 256
CENTER = np.array([M.PROFILE_CENTER, M.PROFILE_CENTER], dtype=np.int64)   # (128, 128)
_XY = [M.COL["x"], M.COL["y"]]             # columns of a curve's point
# The 3^5 moves of (o_x, o_y, o_z, s_x, s_y) by -1, 0, +1 level that Alt-Trans searches.
_STEPS_5D = np.array(np.meshgrid(*[[-1, 0, 1]] * 5, indexing="ij")).reshape(5, -1).T


def _as_vector(vec: np.ndarray) -> np.ndarray:
    """``vec`` as an (N, 17) int64 copy, or CADFormatError."""
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})")
    if not np.issubdtype(vec.dtype, np.integer):
        if not np.all(np.isfinite(vec)) or np.any(vec != np.round(vec)):
            raise CADFormatError("release vector with non-integer values")
    return vec.astype(np.int64)


def _commands(arr: np.ndarray, n_cols: int) -> np.ndarray:
    """The command column of a representation array, checked: (N,) int64 in 0..5."""
    if arr.ndim != 2 or arr.shape[1] != n_cols:
        raise CADFormatError(f"array of shape {arr.shape}, expected (N, {n_cols})")
    cmd = np.asarray(arr[:, 0])
    if not np.all(np.isfinite(cmd)):
        raise CADFormatError("non-finite command")
    cmd = np.rint(cmd).astype(np.int64)
    if np.any((cmd < 0) | (cmd >= M.N_COMMANDS)):
        raise CADFormatError(f"command outside 0..{M.N_COMMANDS - 1}")
    return cmd


def _mask_unused(vec: np.ndarray) -> np.ndarray:
    """Write PAD_VAL to every parameter its row's command does not use (in place)."""
    used = M.CMD_ARGS_MASK[vec[:, 0]]
    vec[:, 1:][~used] = M.PAD_VAL
    return vec


def _clip_levels(a: np.ndarray) -> np.ndarray:
    return np.clip(a, 0, LEVELS - 1)


def _loops(cmd: np.ndarray) -> list[list[int]]:
    """The rows of each loop: runs of curve rows, each opened by a SOL (or by no SOL at all,
    in a prediction) and closed by any non-curve row."""
    loops: list[list[int]] = []
    current: list[int] | None = None
    for i, c in enumerate(cmd):
        if c in M.CURVE_COMMANDS:
            if current is None:
                current = []
                loops.append(current)
            current.append(i)
        else:
            current = [] if c == M.SOL_IDX else None
            if c == M.SOL_IDX:
                loops.append(current)
    return [lp for lp in loops if lp]


class Representation:
    """One command representation: a reversible map from the release's (N, 17) vector.

    Attributes: ``name``; ``arg_names`` (n_args,); ``cmd_args_mask`` (6, n_args) bool, which
    parameters each command uses; ``discrete_args`` indices (into the n_args parameters)
    scored and learned as classes; ``arg_levels`` (n_args,) how many values each parameter
    takes (256 for a quantised continuous one, 0 for a continuous float one, the class count
    for a discrete one); ``quantized``; ``dtype`` of the encoded array.
    """

    name: str = "ours"
    quantized: bool = True
    dtype = np.int64

    def __init__(self) -> None:
        self.arg_names: tuple[str, ...] = M.PARAM_NAMES
        self.cmd_args_mask: np.ndarray = M.CMD_ARGS_MASK.copy()
        self.discrete_args: tuple[int, ...] = tuple(M.DISCRETE_ARGS)

    # --- derived ----------------------------------------------------------------------
    @property
    def n_args(self) -> int:
        return len(self.arg_names)

    @property
    def discrete_mask(self) -> np.ndarray:
        mask = np.zeros(self.n_args, dtype=bool)
        mask[list(self.discrete_args)] = True
        return mask

    @property
    def continuous_args(self) -> tuple[int, ...]:
        return tuple(i for i in range(self.n_args) if i not in self.discrete_args)

    @property
    def arg_levels(self) -> tuple[int, ...]:
        n_classes = {"f": 2, "b": len(M.EXTRUDE_OPERATIONS), "u": len(M.EXTENT_TYPES)}
        return tuple(n_classes[self.arg_names[i]] if i in self.discrete_args
                     else (LEVELS if self.quantized else 0) for i in range(self.n_args))

    def arg_index(self, name: str) -> int:
        return self.arg_names.index(name)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, n_args={self.n_args})"

    # --- the map ----------------------------------------------------------------------
    def encode(self, vec: np.ndarray) -> np.ndarray:
        """Release vector (N, 17) int -> this representation's (N, 1 + n_args) array."""
        return _as_vector(vec)

    def decode(self, arr: np.ndarray) -> np.ndarray:
        """(N, 1 + n_args) array -> release vector (N, 17) int64 (unused = -1)."""
        arr = np.asarray(arr)
        cmd = _commands(arr, M.N_COLS)
        out = np.rint(np.nan_to_num(arr.astype(np.float64), nan=M.PAD_VAL)).astype(np.int64)
        out[:, 0] = cmd
        return _mask_unused(out)


class OursRepresentation(Representation):
    """``ours``: the release vector itself."""

    name = "ours"


class RelativeRepresentation(Representation):
    """``rel`` (Alt-Rel): curve points relative to the previous curve's, mod 256."""

    name = "rel"

    def __init__(self) -> None:
        super().__init__()
        names = list(M.PARAM_NAMES)
        names[M.ARG["x"]], names[M.ARG["y"]] = "dx", "dy"
        self.arg_names = tuple(names)

    def encode(self, vec: np.ndarray) -> np.ndarray:
        vec = _as_vector(vec)
        out = vec.copy()
        ref = CENTER
        for i, c in enumerate(vec[:, 0]):
            if c == M.EXT_IDX:
                ref = CENTER                  # every profile starts at (128, 128)
            elif c in M.CURVE_COMMANDS:
                p = vec[i, _XY]
                out[i, _XY] = np.mod(p - ref + M.PROFILE_CENTER, LEVELS)
                ref = p
        return out

    def decode(self, arr: np.ndarray) -> np.ndarray:
        out = super().decode(arr)
        ref = CENTER
        for i, c in enumerate(out[:, 0]):
            if c == M.EXT_IDX:
                ref = CENTER
            elif c in M.CURVE_COMMANDS:
                d = _clip_levels(out[i, _XY])
                ref = np.mod(ref + d - M.PROFILE_CENTER, LEVELS)
                out[i, _XY] = ref
        return out


class TransRepresentation(Representation):
    """``trans`` (Alt-Trans): Ext carries the plane origin (p_x, p_y, p_z, world frame) and
    the profile start (s_x, s_y, plane frame); n_args = 18."""

    name = "trans"
    _ORIGIN = [M.COL["p_x"], M.COL["p_y"], M.COL["p_z"]]
    _ANGLES = [M.COL["theta"], M.COL["phi"], M.COL["gamma"]]

    def __init__(self) -> None:
        super().__init__()
        self.arg_names = M.PARAM_NAMES + ("s_x", "s_y")
        mask = np.zeros((M.N_COMMANDS, self.n_args), dtype=bool)
        mask[:, :M.N_ARGS] = M.CMD_ARGS_MASK
        mask[M.EXT_IDX, M.N_ARGS:] = True
        self.cmd_args_mask = mask
        self._start = [1 + M.N_ARGS, 2 + M.N_ARGS]     # columns of s_x, s_y

    @staticmethod
    def _axes(angle_levels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        theta, phi, gamma = (float(a) for a in dequantize_angle(_clip_levels(angle_levels)))
        return axes_from_angles(theta, phi, gamma)

    @staticmethod
    def _compose(o_levels: np.ndarray, s_levels: np.ndarray, x_axis: np.ndarray,
                 y_axis: np.ndarray) -> np.ndarray:
        """Start point levels (..., 3) from origin levels (..., 3) and start levels (..., 2)."""
        o = dequantize_unit(o_levels)
        s = dequantize_unit(s_levels)
        p = o + s[..., :1] * x_axis + s[..., 1:2] * y_axis
        return quantize_unit(p)

    def encode(self, vec: np.ndarray) -> np.ndarray:
        vec = _as_vector(vec)
        out = np.full((len(vec), 1 + self.n_args), M.PAD_VAL, dtype=np.int64)
        out[:, :M.N_COLS] = vec
        for i in np.flatnonzero(vec[:, 0] == M.EXT_IDX):
            normal, x_axis, y_axis = self._axes(vec[i, self._ANGLES])
            p_levels = vec[i, self._ORIGIN]
            p = dequantize_unit(p_levels)
            o = float(np.dot(p, normal)) * normal      # the world origin projected on the plane
            s = np.array([np.dot(p, x_axis), np.dot(p, y_axis)])
            exact = np.concatenate([(o + 1) / 2 * LEVELS, (s + 1) / 2 * LEVELS])
            cand = _clip_levels(np.round(exact).astype(np.int64) + _STEPS_5D)
            ok = np.all(self._compose(cand[:, :3], cand[:, 3:], x_axis, y_axis) == p_levels, axis=1)
            if ok.any():
                dist = np.sum((cand - exact) ** 2, axis=1)
                best = cand[np.flatnonzero(ok)[np.argmin(dist[ok])]]
            else:
                best = _clip_levels(np.round(exact).astype(np.int64))
            out[i, self._ORIGIN] = best[:3]
            out[i, self._start] = best[3:]
        return out

    def decode(self, arr: np.ndarray) -> np.ndarray:
        arr = np.asarray(arr)
        cmd = _commands(arr, 1 + self.n_args)
        full = np.rint(np.nan_to_num(arr.astype(np.float64), nan=M.PAD_VAL)).astype(np.int64)
        out = full[:, :M.N_COLS].copy()
        out[:, 0] = cmd
        for i in np.flatnonzero(cmd == M.EXT_IDX):
            _, x_axis, y_axis = self._axes(full[i, self._ANGLES])
            out[i, self._ORIGIN] = self._compose(_clip_levels(full[i, self._ORIGIN]),
                                                 _clip_levels(full[i, self._start]), x_axis, y_axis)
        return _mask_unused(out)


class ArcMidRepresentation(Representation):
    """``arcmid`` (Alt-ArcMid): an arc as (x, y, m_x, m_y), end and mid point levels."""

    name = "arcmid"
    _MID = [M.COL["alpha"], M.COL["f"]]     # m_x, m_y take the columns of alpha, f

    def __init__(self, snap: int = 1) -> None:
        super().__init__()
        self.snap = int(snap)
        names = list(M.PARAM_NAMES)
        names[M.ARG["alpha"]], names[M.ARG["f"]] = "m_x", "m_y"
        self.arg_names = tuple(names)
        self.discrete_args = tuple(M.ARG[n] for n in ("b", "u"))

    @staticmethod
    def _starts(vec: np.ndarray, rows: list[int]) -> list[np.ndarray]:
        """Each curve's start in a loop: the previous curve's end (the first: the last's)."""
        ends = [vec[i, _XY].astype(np.float64) for i in rows]
        return [ends[k - 1] for k in range(len(rows))]

    def encode(self, vec: np.ndarray) -> np.ndarray:
        vec = _as_vector(vec)
        out = vec.copy()
        for rows in _loops(vec[:, 0]):
            for i, start in zip(rows, self._starts(vec, rows)):
                if vec[i, 0] != M.ARC_IDX:
                    continue
                end = vec[i, _XY].astype(np.float64)
                sweep = float(dequantize_sweep(vec[i, M.COL["alpha"]]))
                ccw = bool(vec[i, M.COL["f"]] == 1)
                mid = Arc.from_ends(start, end, sweep, ccw).mid
                out[i, self._MID] = self._snap_mid(start, mid, end, int(vec[i, M.COL["alpha"]]), ccw)
        return out

    def _snap_mid(self, start: np.ndarray, mid: np.ndarray, end: np.ndarray, alpha: int,
                  ccw: bool) -> np.ndarray:
        """The mid point's levels: among the lattice points within SNAP levels of the rounded
        mid point, the one that decodes to the arc's own direction, then to the nearest sweep
        level, then lies nearest the true mid point (plain rounding where SNAP = 0)."""
        base = np.round(mid).astype(np.int64)
        best, best_key = _clip_levels(base), None
        for dx in range(-self.snap, self.snap + 1):
            for dy in range(-self.snap, self.snap + 1):
                cand = _clip_levels(base + (dx, dy))
                sweep, sense = self.sweep_and_direction(start, cand.astype(np.float64), end)
                err = abs(min(int(quantize_sweep(sweep)), LEVELS - 1) - alpha)
                key = (sense != ccw, err, float(np.sum((cand - mid) ** 2)))
                if best_key is None or key < best_key:
                    best, best_key = cand, key
        return best

    @staticmethod
    def sweep_and_direction(start: np.ndarray, mid: np.ndarray, end: np.ndarray
                            ) -> tuple[float, bool]:
        """The sweep (radians, in [0, 2 pi]) and sense (True: counter-clockwise) of the arc
        from ``start`` through ``mid`` to ``end``.

        The inscribed angle at the mid point is pi - sweep / 2; the turn start -> mid -> end
        is to the left for a counter-clockwise arc. Degenerate points give a definite answer:
        collinear with the mid point between the ends, sweep 0; a mid point on an end, 2 pi.
        """
        u, w = start - mid, end - mid
        cross = float(u[0] * w[1] - u[1] * w[0])
        dot = float(u[0] * w[0] + u[1] * w[1])
        inscribed = math.atan2(abs(cross), dot)          # in [0, pi]
        turn = (mid[0] - start[0]) * (end[1] - mid[1]) - (mid[1] - start[1]) * (end[0] - mid[0])
        return 2 * math.pi - 2 * inscribed, bool(turn >= 0)

    def decode(self, arr: np.ndarray) -> np.ndarray:
        arr = np.asarray(arr)
        cmd = _commands(arr, M.N_COLS)
        src = np.rint(np.nan_to_num(arr.astype(np.float64), nan=M.PAD_VAL)).astype(np.int64)
        src[:, 0] = cmd
        out = src.copy()
        for rows in _loops(cmd):
            starts = [_clip_levels(s) for s in self._starts(src, rows)]
            for i, start in zip(rows, starts):
                if cmd[i] != M.ARC_IDX:
                    continue
                end = _clip_levels(src[i, _XY]).astype(np.float64)
                mid = _clip_levels(src[i, self._MID]).astype(np.float64)
                sweep, ccw = self.sweep_and_direction(start, mid, end)
                out[i, M.COL["alpha"]] = min(int(quantize_sweep(sweep)), LEVELS - 1)
                out[i, M.COL["f"]] = int(ccw)
        return _mask_unused(out)


class RegressionRepresentation(Representation):
    """``regr`` (Alt-Regr): float32, continuous parameters q / 128 - 1, discrete as is."""

    name = "regr"
    quantized = False
    dtype = np.float32

    def encode(self, vec: np.ndarray) -> np.ndarray:
        vec = _as_vector(vec)
        out = vec.astype(np.float32)
        used = M.CMD_ARGS_MASK[vec[:, 0]]
        cont = used & ~self.discrete_mask[None, :]
        args = out[:, 1:]
        args[cont] = vec[:, 1:][cont] / (LEVELS / 2) - 1.0
        args[~used] = M.PAD_VAL
        return out

    def decode(self, arr: np.ndarray) -> np.ndarray:
        arr = np.asarray(arr, dtype=np.float64)
        cmd = _commands(arr, M.N_COLS)
        values = np.nan_to_num(arr[:, 1:], nan=-1.0, posinf=1.0, neginf=-1.0)
        levels = _clip_levels(np.rint((values + 1.0) * (LEVELS / 2))).astype(np.int64)
        discrete = np.rint(values).astype(np.int64)
        out = np.empty((len(arr), M.N_COLS), dtype=np.int64)
        out[:, 0] = cmd
        out[:, 1:] = np.where(self.discrete_mask[None, :], discrete, levels)
        return _mask_unused(out)


_REPRESENTATIONS = {cls.name: cls for cls in (
    OursRepresentation, RelativeRepresentation, TransRepresentation, ArcMidRepresentation,
    RegressionRepresentation)}
REPRESENTATIONS: tuple[str, ...] = tuple(_REPRESENTATIONS)


def get_representation(name: str) -> Representation:
    """The representation called ``name``: one of :data:`REPRESENTATIONS`."""
    try:
        return _REPRESENTATIONS[name]()
    except KeyError:
        raise ValueError(f"unknown representation {name!r}: expected one of {REPRESENTATIONS}") from None


def measure_roundtrip(rep: Representation, vectors) -> dict:
    """How much ``rep.decode(rep.encode(v))`` changes release vectors ``v``.

    Returns ``n_vectors``, ``changed_vectors``, ``n_values`` (used parameters in all),
    ``changed_values``, ``max_level_error`` and ``changed_by_arg`` ({name: count}).
    """
    out = {"n_vectors": 0, "changed_vectors": 0, "n_values": 0, "changed_values": 0,
           "max_level_error": 0, "changed_by_arg": {}}
    for vec in vectors:
        vec = _as_vector(vec)
        back = rep.decode(rep.encode(vec))
        diff = back != vec
        out["n_vectors"] += 1
        out["n_values"] += int(M.CMD_ARGS_MASK[vec[:, 0]].sum())
        if diff.any():
            out["changed_vectors"] += 1
            out["changed_values"] += int(diff[:, 1:].sum())
            out["max_level_error"] = max(out["max_level_error"], int(np.abs(back - vec).max()))
            for k in np.flatnonzero(diff[:, 1:].any(axis=0)):
                name = M.PARAM_NAMES[k]
                out["changed_by_arg"][name] = out["changed_by_arg"].get(name, 0) + int(diff[:, 1 + k].sum())
    return out
