"""The sequence model: sketch-extrude pairs, and their (N, 17) vectors.

A :class:`CADSequence` is a list of :class:`Extrude` s, each a profile on a sketch plane,
extruded and combined with the body so far. It lives either in model units (as read from a
JSON file, with Onshape's bounding box) or in normalised units (decoded from a vector); the
vector encoding (format.md section 3) and its one decoder are :meth:`CADSequence.to_vector`
and :meth:`CADSequence.from_vector`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import macro as M
from .curves import Arc, Circle, Line, Loop, Profile
from .errors import CADFormatError
from .plane import Encoding, SketchPlane, check_encoding


@dataclass
class Extrude:
    """One sketch-extrude pair.

    ``profile`` is in ``plane``'s local coordinates. ``sketch_size`` is the profile's size
    (format.md section 3 step 2), stored rather than recomputed so a decoded vector encodes
    back to itself. ``anchor`` is the plane point that the vector frame's (128, 128) stands
    for: the profile's start point for a model read from JSON, the plane origin for a decoded
    one (whose circles' start points moved with quantisation). ``extent_one`` is along the normal (may be negative); ``extent_two`` is
    used by two-sided extrusions only, against the normal.
    """

    profile: Profile
    plane: SketchPlane
    sketch_size: float
    extent_one: float
    extent_two: float = 0.0
    operation: int = M.NEW_BODY
    extent_type: int = M.ONE_SIDED
    anchor: np.ndarray | None = None      # (2,) None: the profile's start point

    @property
    def anchor_point(self) -> np.ndarray:
        return self.profile.start if self.anchor is None else self.anchor

    def scaled(self, scale: float) -> "Extrude":
        """The same extrusion with every length scaled about the world origin."""
        return replace(self, profile=self.profile.transformed(np.zeros(2), scale),
                       plane=self.plane.scaled(scale), sketch_size=self.sketch_size * scale,
                       extent_one=self.extent_one * scale, extent_two=self.extent_two * scale,
                       anchor=None if self.anchor is None else self.anchor * scale)


@dataclass
class CADSequence:
    extrudes: list[Extrude] = field(default_factory=list)
    bbox: np.ndarray | None = None     # (2, 3) [min, max] Onshape's box, model units
    normalized: bool = False           # True: already in the [-1, 1] cube (decoded)
    name: str | None = None

    # --- normalisation ---------------------------------------------------------------
    def normalization_scale(self) -> float:
        """The factor that brings this model into the cube: 0.75 / max |bbox corner|."""
        if self.normalized:
            return 1.0
        if self.bbox is None:
            raise CADFormatError("model has no bounding box to normalise by", self.name)
        extent = float(np.max(np.abs(self.bbox)))
        if not extent > 0 or not math.isfinite(extent):
            raise CADFormatError(f"degenerate bounding box {self.bbox.tolist()}", self.name)
        return M.NORM_FACTOR / extent

    def normalize(self) -> "CADSequence":
        """This model in normalised units (the cube of format.md section 3 step 3)."""
        scale = self.normalization_scale()
        bbox = None if self.bbox is None else self.bbox * scale
        return CADSequence([e.scaled(scale) for e in self.extrudes], bbox, True, self.name)

    # --- vectors ---------------------------------------------------------------------
    def to_vector(self, encoding: Encoding = "release") -> np.ndarray:
        """(N, 17) int64 vector: normalised, quantised, unpadded, ending in one EOS row.

        Raises CADFormatError if the model is beyond the dataset's limits.
        """
        check_encoding(encoding)
        scale = self.normalization_scale()
        if len(self.extrudes) > M.MAX_N_EXT:
            raise CADFormatError(f"{len(self.extrudes)} extrusions > {M.MAX_N_EXT}", self.name)
        rows: list[np.ndarray] = []
        for ext in self.extrudes:
            rows.extend(_encode_extrude(ext, scale, encoding, self.name))
        rows.append(M.eos_row())
        if len(rows) > M.MAX_TOTAL_LEN:
            raise CADFormatError(f"{len(rows)} rows > {M.MAX_TOTAL_LEN}", self.name)
        return np.stack(rows).astype(np.int64)

    @classmethod
    def from_vector(cls, vec: np.ndarray, name: str | None = None) -> "CADSequence":
        """Decode an (N, 17) vector (padding allowed) into normalised units.

        Raises CADFormatError where the rows do not form sketch-extrude pairs.
        """
        return _decode(np.asarray(vec), name)


# --- quantisation (format.md section 3 step 5) ----------------------------------------

N = M.ARGS_DIM


def _q(u: np.ndarray | float) -> np.ndarray:
    """u in [0, 1] -> level in [0, 255]."""
    if type(u) in (float, np.float64) and math.isfinite(x := float(u) * N):
        return np.int64(min(max(round(x), 0), N - 1))        # a number: the same, on floats
    return np.clip(np.round(np.asarray(u) * N), 0, N - 1).astype(np.int64)


def quantize_unit(v):      # [-1, 1]: p_x, p_y, p_z, e1, e2
    return _q((np.asarray(v) + 1.0) / 2)


def quantize_size(v):      # [0, 2]: s
    return _q(np.asarray(v) / 2)


def quantize_angle(v):     # [-pi, pi]: theta, phi, gamma
    return _q((np.asarray(v) / np.pi + 1.0) / 2)


def quantize_sweep(v):     # [0, 2 pi], at least 1: alpha
    return np.maximum(_q(np.asarray(v) / (2 * np.pi)), 1)


def dequantize_unit(q):
    return np.asarray(q) / N * 2 - 1.0


def dequantize_size(q):
    return np.asarray(q) / N * 2


def dequantize_angle(q):
    return (np.asarray(q) / N * 2 - 1.0) * np.pi


def dequantize_sweep(q):
    return np.asarray(q) / N * 2 * np.pi


def _row(cmd: int, **params: int) -> np.ndarray:
    row = np.full(M.N_COLS, M.PAD_VAL, dtype=np.int64)
    row[0] = cmd
    for name, value in params.items():
        row[M.COL[name]] = int(value)
    return row


def _encode_extrude(ext: Extrude, scale: float, encoding: Encoding, name: str | None) -> list[np.ndarray]:
    profile = ext.profile
    if len(profile.loops) > M.MAX_N_LOOPS:
        raise CADFormatError(f"{len(profile.loops)} loops in a profile > {M.MAX_N_LOOPS}", name)
    if not ext.sketch_size > 0:
        raise CADFormatError("profile of zero size", name)  # noqa
    start = ext.anchor_point
    # Profile into levels: start point at (128, 128), sketch_size at 95 levels.
    level = M.PROFILE_HALF / ext.sketch_size
    rows: list[np.ndarray] = []
    for loop in profile.loops:
        if len(loop.curves) + 1 > M.MAX_N_CURVES:
            raise CADFormatError(f"{len(loop.curves) + 1} rows in a loop > {M.MAX_N_CURVES}", name)
        rows.append(_row(M.SOL_IDX))
        for curve in loop.curves:
            c = curve.transformed(-start, level)
            if isinstance(curve, Circle):
                center = np.clip(np.round(c.center + M.PROFILE_CENTER), 0, N - 1)
                radius = np.clip(np.round(c.radius), 1, N - 1)
                rows.append(_row(M.CIRCLE_IDX, x=center[0], y=center[1], r=radius))
                continue
            end = np.clip(np.round(c.end + M.PROFILE_CENTER), 0, N - 1)
            if isinstance(curve, Line):
                rows.append(_row(M.LINE_IDX, x=end[0], y=end[1]))
            else:
                rows.append(_row(M.ARC_IDX, x=end[0], y=end[1],
                                 alpha=quantize_sweep(curve.sweep), f=int(curve.ccw)))
    theta, phi, gamma = ext.plane.angles(encoding)
    x_axis, y_axis = ext.plane.encoded_axes(encoding, (theta, phi, gamma))
    sketch_pos = start[0] * x_axis + start[1] * y_axis + ext.plane.origin
    p = quantize_unit(sketch_pos * scale)
    rows.append(_row(
        M.EXT_IDX,
        theta=quantize_angle(theta), phi=quantize_angle(phi), gamma=quantize_angle(gamma),
        p_x=p[0], p_y=p[1], p_z=p[2], s=quantize_size(ext.sketch_size * scale),
        e1=quantize_unit(ext.extent_one * scale), e2=quantize_unit(ext.extent_two * scale),
        b=ext.operation, u=ext.extent_type))
    return rows


MIN_DECODED_SIZE = 1e-9


def _decode(vec: np.ndarray, name: str | None) -> CADSequence:
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})", name)
    vec = vec.astype(np.int64)
    extrudes: list[Extrude] = []
    loops: list[list[np.ndarray]] = []     # rows of the pending profile, per loop
    for i, row in enumerate(vec):
        cmd = int(row[0])
        if cmd == M.EOS_IDX:
            break
        if cmd == M.SOL_IDX:
            loops.append([])
        elif cmd in M.CURVE_COMMANDS:
            if not loops:
                raise CADFormatError(f"row {i}: curve before any SOL", name)
            loops[-1].append(row)
        elif cmd == M.EXT_IDX:
            extrudes.append(_decode_extrude(loops, row, i, name))
            loops = []
        else:
            raise CADFormatError(f"row {i}: unknown command {cmd}", name)
    if loops:
        raise CADFormatError("sketch rows after the last extrusion", name)
    return CADSequence(extrudes, None, True, name)


def _decode_extrude(loop_rows: list[list[np.ndarray]], ext_row: np.ndarray, i: int,
                    name: str | None) -> Extrude:
    a = ext_row[1:]
    g = M.ARG
    # A profile whose size quantised to level 0 is decoded at a vanishing but non-zero size,
    # so that its curves' levels survive the round trip (its solid is degenerate either way).
    s = max(float(dequantize_size(a[g["s"]])), MIN_DECODED_SIZE)
    if not loop_rows or any(len(r) == 0 for r in loop_rows):
        raise CADFormatError(f"row {i}: extrusion of an empty profile or loop", name)
    to_local = s / M.PROFILE_HALF           # levels -> normalised units, start at the origin

    def point(row: np.ndarray) -> np.ndarray:
        return (row[1:3].astype(np.float64) - M.PROFILE_CENTER) * to_local

    loops: list[Loop] = []
    for rows in loop_rows:
        if len(rows) == 1 and int(rows[0][0]) == M.CIRCLE_IDX:
            r = rows[0]
            loops.append(Loop([Circle(point(r), float(r[1 + g["r"]]) * to_local)]))
            continue
        ends = [point(r) for r in rows]
        curves = []
        for k, r in enumerate(rows):
            start, end = ends[k - 1], ends[k]
            cmd = int(r[0])
            if cmd == M.LINE_IDX:
                curves.append(Line(start, end))
            elif cmd == M.ARC_IDX:
                curves.append(Arc.from_ends(start, end, float(dequantize_sweep(r[1 + g["alpha"]])),
                                            bool(r[1 + g["f"]] == 1)))
            else:
                raise CADFormatError(f"row {i}: a circle inside a loop of other curves", name)
        loops.append(Loop(curves))
    theta, phi, gamma = (float(dequantize_angle(a[g[k]])) for k in ("theta", "phi", "gamma"))
    origin = dequantize_unit(a[[g["p_x"], g["p_y"], g["p_z"]]]).astype(np.float64)
    b, u = int(a[g["b"]]), int(a[g["u"]])
    if not 0 <= b < len(M.EXTRUDE_OPERATIONS) or not 0 <= u < len(M.EXTENT_TYPES):
        raise CADFormatError(f"row {i}: boolean {b} or extent type {u} out of range", name)
    return Extrude(Profile(loops), SketchPlane.from_angles(origin, theta, phi, gamma), s,
                   float(dequantize_unit(a[g["e1"]])), float(dequantize_unit(a[g["e2"]])), b, u,
                   anchor=np.zeros(2))


# --- the release's segment rules (format.md section 5, "What is scored") -----------------

def release_rows(vec: np.ndarray, name: str | None = None) -> np.ndarray:
    """The rows the release's ``CADSequence.from_vector`` builds, as a well-formed vector.

    ``vec`` (N, 17): the rows the release scores (the raw prediction cut at the ground
    truth's length; EOS rows anywhere). Its segment rules, at the vector level:

    - the rows are split after every Ext row; rows after the last Ext are ignored (a
      dangling sketch is no error); no Ext at all leaves no extrusion;
    - a segment must start with SOL, else the model is invalid (CADFormatError naming the
      segment's rows: "row i: a segment that does not start with SOL: ...");
    - within a segment the profile stops at its first EOS row (rows from it up to the Ext
      row are ignored); loops start at its SOL rows, and a loop with no curve (SOL followed
      by SOL or by the profile's end) is dropped.

    Returns (M, 17) int64: the kept SOL / curve / Ext rows, ending in one EOS row; a segment
    whose loops were all dropped keeps its SOL and Ext rows (an empty profile, which the
    decoder rejects as the release's builder fails on it). Curve rows are not checked here
    (the decoder does: e.g. a circle inside a loop of lines).
    """
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})", name)
    vec = vec.astype(np.int64)
    cmd = vec[:, 0]
    bad = np.flatnonzero((cmd < 0) | (cmd >= M.N_COMMANDS))
    if bad.size:
        raise CADFormatError(f"row {bad[0]}: unknown command {cmd[bad[0]]}", name)
    rows: list[np.ndarray] = []
    start = 0
    for end in np.flatnonzero(cmd == M.EXT_IDX):
        if cmd[start] != M.SOL_IDX:
            raise CADFormatError(f"row {start}: a segment that does not start with SOL: "
                                 f"{M.COMMANDS[cmd[start]]}, its rows {start}..{end}", name)
        stop = start + next((k for k, c in enumerate(cmd[start:end]) if c == M.EOS_IDX),
                            end - start)
        kept: list[np.ndarray] = []
        i = start
        while i < stop:                       # cmd[i] is SOL here
            j = i + 1
            while j < stop and cmd[j] != M.SOL_IDX:
                j += 1
            if j > i + 1:                     # a loop with at least one curve
                kept.extend(vec[i:j])
            i = j
        rows.extend(kept if kept else [vec[start]])
        rows.append(vec[end])
        start = end + 1
    rows.append(M.eos_row())
    return np.stack(rows).astype(np.int64)



#: How a generated (decoded) vector is read into a solid: ``release`` (the release's rules,
#: the default) or ``strict`` (its rows as they are).
GENERATION_PROTOCOLS: tuple[str, ...] = ("release", "strict")


def generated_rows(vec: np.ndarray, protocol: str = "release", name: str | None = None
                   ) -> np.ndarray:
    """The vector whose solid a generated model (a decoded latent: no ground truth to cut
    at) is built from, ending in one EOS row, by ``protocol``:

    - ``release``: the decoded rows before their first EOS (what the release's ``test.py``
      saves of a decoded latent, ``out_vec[:seq_len]``; a vector with no EOS, which it
      skips, is read whole here), then :func:`release_rows`: sketch rows after the last
      extrusion dropped, a loop with no curve dropped, a segment that does not start with
      SOL a CADFormatError (naming ``name``);
    - ``strict``: the rows up to and including the first EOS as they are (the solid builder
      rejects a dangling sketch, an empty loop...).

    Where the two differ, the strict vector does not build (it holds what release_rows
    drops, which the decoder rejects): see :func:`strict_reason`.
    """
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})", name)
    if protocol not in GENERATION_PROTOCOLS:
        raise ValueError(f"protocol={protocol!r}: expected one of "
                         f"{', '.join(GENERATION_PROTOCOLS)}")
    vec = vec.astype(np.int64)
    eos = np.flatnonzero(vec[:, 0] == M.EOS_IDX)
    body = vec[: eos[0]] if len(eos) else vec
    if protocol == "release":
        return release_rows(body, name)
    return np.concatenate([body, M.eos_row()[None]]).astype(np.int64)


def strict_reason(vec: np.ndarray, name: str | None = None) -> str | None:
    """Where the strict reading of a generated vector differs from the release's, the reason
    it is invalid (the decoder's, e.g. "sketch rows after the last extrusion"); None where
    the two read the same rows, so the strict verdict is the release's (the solid is the
    same). The strict vector then never decodes: the rows release_rows drops are rows the
    decoder rejects (a dangling sketch, an empty loop, a segment without SOL), so no second
    solid is built to count both."""
    strict = generated_rows(vec, "strict", name)
    try:
        release = generated_rows(vec, "release", name)
    except CADFormatError:
        release = None
    if release is not None and np.array_equal(release, strict):
        return None
    try:
        CADSequence.from_vector(strict, name)
    except CADFormatError as e:
        return e.reason
    # Not reached by the decoder's rules (the docstring's argument); say so rather than guess.
    raise AssertionError(f"{name}: the strict rows decode although the release rows differ")
