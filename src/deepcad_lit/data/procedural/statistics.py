"""The statistics that the task and the benchmark print beside the real data's."""

from __future__ import annotations

import math
import os
from collections import Counter
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.errors import CADError
from deepcad_lit.cad.json_io import load_json

from .dataset import _default_workers, _pool


def vector_statistics(vectors: Iterable[np.ndarray]) -> dict[str, Any]:
    """Per-model statistics of (N, 17) vectors: ``seq_len`` (rows incl. the EOS), ``n_ext``,
    ``loops_per_profile``, ``curves`` (Line/Arc/Circle counts), ``operations``,
    ``extent_types``."""
    seq_len, n_ext, loops = [], [], []
    curves: Counter = Counter()
    ops: Counter = Counter()
    extents: Counter = Counter()
    for vec in vectors:
        vec = np.asarray(vec)
        cmds = vec[:, 0]
        eos = np.flatnonzero(cmds == M.EOS_IDX)
        end = int(eos[0]) + 1 if eos.size else len(vec)
        vec, cmds = vec[:end], cmds[:end]
        seq_len.append(end)
        n_ext.append(int(np.count_nonzero(cmds == M.EXT_IDX)))
        n_loops = 0
        for row in vec:
            c = int(row[0])
            if c == M.SOL_IDX:
                n_loops += 1
            elif c == M.EXT_IDX:
                loops.append(n_loops)
                n_loops = 0
                ops[int(row[M.COL["b"]])] += 1
                extents[int(row[M.COL["u"]])] += 1
            elif c in M.CURVE_COMMANDS:
                curves[M.COMMANDS[c]] += 1
    return {"seq_len": np.asarray(seq_len), "n_ext": np.asarray(n_ext), "loops_per_profile": np.asarray(loops),
            "curves": {k: curves.get(k, 0) for k in ("Line", "Arc", "Circle")},
            "operations": {M.EXTRUDE_OPERATIONS[k]: ops.get(k, 0) for k in range(len(M.EXTRUDE_OPERATIONS))},
            "extent_types": {M.EXTENT_TYPES[k]: extents.get(k, 0) for k in range(len(M.EXTENT_TYPES))}}


def _load_vector(path: str) -> np.ndarray | None:
    try:
        return load_json(path).to_vector("release")
    except CADError:
        return None


def reference_statistics(json_dir: str | os.PathLike, max_files: int | None = None,
                         workers: int | None = None) -> dict[str, Any]:
    """:func:`vector_statistics` of the real models in ``json_dir`` that convert (every
    ``len // max_files``-th file when ``max_files`` is given); ``n_files``, ``n_converted``."""
    files = sorted(str(p) for p in Path(json_dir).glob("*.json"))
    if max_files is not None and len(files) > max_files:
        files = files[:: math.ceil(len(files) / max_files)]
    workers = _default_workers() if workers is None else workers
    if workers > 1 and len(files) > 64:
        with _pool(workers) as pool:
            vecs = list(pool.map(_load_vector, files, chunksize=32))
    else:
        vecs = [_load_vector(f) for f in files]
    kept = [v for v in vecs if v is not None]
    stats = vector_statistics(kept)
    stats.update(n_files=len(files), n_converted=len(kept))
    return stats


SEQ_LEN_BINS = (0, 5, 8, 11, 15, 20, 25, 30, 40, 50, 61)


def histograms(stats: dict[str, Any]) -> dict[str, np.ndarray]:
    """Shares (summing to 1) of sequence length over :data:`SEQ_LEN_BINS` and of the
    extrusion count 1..10."""
    seq, ext = stats["seq_len"], stats["n_ext"]
    n = max(len(seq), 1)
    return {"seq_len": np.histogram(seq, bins=SEQ_LEN_BINS)[0] / n,
            "n_ext": np.array([np.count_nonzero(ext == k) for k in range(1, M.MAX_N_EXT + 1)]) / n}


def curve_shares(stats: dict[str, Any]) -> dict[str, float]:
    total = max(sum(stats["curves"].values()), 1)
    return {k: v / total for k, v in stats["curves"].items()}


def format_comparison(generated: dict[str, Any], real: dict[str, Any] | None = None) -> str:
    """The histograms and mixes of ``generated`` beside those of ``real`` (if given), as text."""
    hg = histograms(generated)
    hr = histograms(real) if real is not None else None
    head = "  generated" + ("       real" if real is not None else "")
    lines = [f"models: {len(generated['seq_len'])}" + (f" generated, {len(real['seq_len'])} real" if real else "")]

    def col(name, k, fmt="{:>10.1%}"):
        s = fmt.format(hg[name][k])
        return s + (fmt.format(hr[name][k]) if hr is not None else "")
    lines.append("sequence length (rows incl. EOS)" + head)
    for k in range(len(SEQ_LEN_BINS) - 1):
        lo, hi = SEQ_LEN_BINS[k], SEQ_LEN_BINS[k + 1] - 1
        lines.append(f"  {lo:>2}-{hi:<2}                          " + col("seq_len", k))
    lines.append("extrusions per model                " + head.strip().rjust(len(head) - 2))
    for k in range(M.MAX_N_EXT):
        lines.append(f"  {k + 1:>2}                             " + col("n_ext", k))

    def summary(s):
        lp = s["loops_per_profile"]
        cs = curve_shares(s)
        return (f"len mean {np.mean(s['seq_len']):.1f} median {np.median(s['seq_len']):.0f}; "
                f"ext mean {np.mean(s['n_ext']):.2f}; loops/profile 1: {np.mean(lp == 1):.0%} 2: {np.mean(lp == 2):.0%} "
                f"3+: {np.mean(lp >= 3):.0%}; curves L/A/C {cs['Line']:.0%}/{cs['Arc']:.0%}/{cs['Circle']:.0%}")
    lines.append("generated: " + summary(generated))
    if real is not None:
        lines.append("real:      " + summary(real))
    return "\n".join(lines)
