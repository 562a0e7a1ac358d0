"""Ours+Aug: training models mixed from two real ones (supplement, "Autoencoding CAD models").

When a model is drawn for training, with probability 0.5 it is mixed with another randomly
drawn model: one or more of its sketch-extrude pairs are replaced by pairs of the other.
A model of a single pair takes no part (neither as the one drawn nor as the other).

A *sketch-extrude pair* in an (N, 17) release vector is one extrusion's rows: its profile's
loops (each ``SOL, curve, curve, ...``) followed by its one ``Ext`` row -- the rows after the
previous ``Ext`` (or from the start) up to and including the next ``Ext``. Each pair is
self-contained: its curves are in its own profile frame and its Ext row holds its plane,
scale, extent and boolean, so a pair can move into another model unchanged.

The mix of ``vec`` (n pairs) and ``other`` (m pairs): draw k uniformly in 1..min(n - 1, m)
(``vec`` keeps at least one pair of its own), k distinct positions of ``vec`` and k distinct
pairs of ``other``; the pairs of ``other``, in their own order, take those positions in
order. The result has n extrusions (<= MAX_N_EXT, as ``vec``), its loops are ``vec``'s or
``other``'s (so within MAX_N_LOOPS / MAX_N_CURVES); a draw whose rows with the EOS exceed
MAX_TOTAL_LEN, or that would put a cut or intersect of ``other`` first (it would cut from
nothing; the real models start with a new body), is drawn again, up to ``max_tries`` times,
then the model is left alone. The mix may still be an invalid solid in a few cases (a cut
through everything; the paper says as much): measured by ``tests/test_data_augment.py``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.errors import CADFormatError

_NO_FIRST = (M.CUT, M.INTERSECT)      # operations that cannot open a model


def split_pairs(vec: np.ndarray) -> list[np.ndarray]:
    """The sketch-extrude pairs of an (N, 17) vector (padding allowed), each (rows, 17).

    Raises CADFormatError where rows before the first EOS do not form pairs: sketch rows
    after the last Ext, or a pair without a SOL.
    """
    vec = np.asarray(vec)
    if vec.ndim != 2 or vec.shape[1] != M.N_COLS:
        raise CADFormatError(f"vector of shape {vec.shape}, expected (N, {M.N_COLS})")
    cmd = vec[:, 0]
    eos = np.flatnonzero(cmd == M.EOS_IDX)
    n = int(eos[0]) if len(eos) else len(vec)
    pairs, start = [], 0
    for i in np.flatnonzero(cmd[:n] == M.EXT_IDX):
        pair = vec[start:i + 1]
        if pair[0, 0] != M.SOL_IDX:
            raise CADFormatError(f"row {start}: a sketch-extrude pair that does not start with SOL")
        pairs.append(pair)
        start = i + 1
    if start != n:
        raise CADFormatError(f"rows {start}..{n - 1}: sketch rows after the last extrusion")
    return pairs


def join_pairs(pairs: list[np.ndarray]) -> np.ndarray:
    """Pairs -> one (N, 17) int64 vector, unpadded, ending in one EOS row."""
    return np.concatenate([*pairs, M.eos_row()[None, :]]).astype(np.int64)


def _operation(pair: np.ndarray) -> int:
    return int(pair[-1, M.COL["b"]])


def mix_pairs(vec: np.ndarray, other: np.ndarray, rng: np.random.Generator,
              max_tries: int = 10) -> np.ndarray | None:
    """``vec`` with some of its pairs replaced by pairs of ``other`` (see the module doc).

    Returns the mixed (N, 17) int64 vector (unpadded, one EOS row), or None where either
    has a single pair or no draw fits the limits within ``max_tries``.
    """
    a, b = split_pairs(vec), split_pairs(other)
    if len(a) < 2 or len(b) < 2:
        return None
    sizes_a = np.array([len(p) for p in a])
    sizes_b = np.array([len(p) for p in b])
    for _ in range(max_tries):
        k = int(rng.integers(1, min(len(a) - 1, len(b)) + 1))
        positions = np.sort(rng.choice(len(a), size=k, replace=False))
        sources = np.sort(rng.choice(len(b), size=k, replace=False))
        rows = sizes_a.sum() - sizes_a[positions].sum() + sizes_b[sources].sum() + 1
        if rows > M.MAX_TOTAL_LEN:
            continue
        if positions[0] == 0 and _operation(b[sources[0]]) in _NO_FIRST:
            continue
        mixed = list(a)
        for pos, src in zip(positions, sources):
            mixed[pos] = b[src]
        return join_pairs(mixed)
    return None


def augment_vector(vec: np.ndarray, other: np.ndarray, rng: np.random.Generator,
                   max_tries: int = 10) -> np.ndarray:
    """The Ours+Aug mix of ``vec`` with ``other`` (always mixes where it can; the 50% draw is
    :class:`Augmenter`'s). Returns an (N, 17) int64 vector, unpadded, one EOS row: the mix,
    or ``vec`` itself (unpadded) where it has one pair, ``other`` has one, or no draw fits.
    """
    mixed = mix_pairs(vec, other, rng, max_tries)
    return join_pairs(split_pairs(vec)) if mixed is None else mixed


class Augmenter:
    """The dataset's Ours+Aug step: with probability ``p`` mix the drawn model with another.

    ``augmenter(vec, sample_other, rng)``: ``sample_other()`` returns another random model's
    (N, 17) vector; it is called only when a mix is due, and again (up to ``max_draws``
    times) while it returns a single-pair model. ``rng`` is the caller's
    ``np.random.Generator`` (one per worker, so runs are reproducible). Returns an (N, 17)
    int64 vector, unpadded, ending in one EOS row. Picklable (plain attributes), so it can
    travel to DataLoader workers.
    """

    def __init__(self, p: float = 0.5, max_draws: int = 5, max_tries: int = 10):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"augmentation probability {p} outside [0, 1]")
        self.p = float(p)
        self.max_draws = int(max_draws)
        self.max_tries = int(max_tries)

    def __repr__(self) -> str:
        return f"Augmenter(p={self.p}, max_draws={self.max_draws}, max_tries={self.max_tries})"

    def __call__(self, vec: np.ndarray, sample_other: Callable[[], np.ndarray],
                 rng: np.random.Generator) -> np.ndarray:
        pairs = split_pairs(vec)
        if len(pairs) < 2 or rng.random() >= self.p:
            return join_pairs(pairs)
        for _ in range(self.max_draws):
            other = np.asarray(sample_other())
            try:
                if len(split_pairs(other)) < 2:
                    continue
            except CADFormatError:
                continue                  # a malformed other model is skipped, not fatal
            mixed = mix_pairs(vec, other, rng, self.max_tries)
            if mixed is not None:
                return mixed
        return join_pairs(pairs)
