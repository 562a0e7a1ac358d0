"""Novelty and uniqueness of generated CAD models (the paper's generation section).

Both compare quantised vectors exactly, after the EOS cut: a model is its rows before its first
EOS row, all 17 columns (unused parameters -1), so two vectors that differ only in their
padding are the same model. Each model is reduced to a 64-bit key of those rows
(:func:`vector_keys`; a collision between two different models has probability ~n^2 / 2^64).

- :class:`Novelty`: the share of generated models whose vector is not among the training
  (reference) vectors.
- :class:`Uniqueness`: the share of generated models that no other generated model repeats
  (a model drawn twice counts against both draws).

Inputs: an (M, T, 17) padded integer tensor / array, or a list of (N_i, 17) arrays.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from ..cad import macro

Vectors = Tensor | np.ndarray | Sequence[np.ndarray]


def _rows(vectors: Vectors) -> list[np.ndarray]:
    if isinstance(vectors, Tensor):
        vectors = vectors.detach().cpu().numpy()
    if isinstance(vectors, np.ndarray):
        if vectors.ndim == 2:
            vectors = vectors[None]
        if vectors.ndim != 3 or vectors.shape[-1] != macro.N_COLS:
            raise ValueError(f"expected (M, T, {macro.N_COLS}) vectors, got shape "
                             f"{vectors.shape}")
        return list(vectors)
    out = []
    for i, v in enumerate(vectors):
        v = np.asarray(v.detach().cpu().numpy() if isinstance(v, Tensor) else v)
        if v.ndim != 2 or v.shape[-1] != macro.N_COLS:
            raise ValueError(f"vector {i}: expected (N, {macro.N_COLS}), got shape {v.shape}")
        out.append(v)
    return out


def vector_keys(vectors: Vectors) -> Tensor:
    """(M,) int64: one key per model, from its rows before the first EOS (all columns).

    >>> a = np.array([[4, *[-1] * 16], [3, *[-1] * 16]])            # SOL, EOS
    >>> b = np.array([[4, *[-1] * 16], [3, *[-1] * 16], [3, *[-1] * 16]])
    >>> k = vector_keys([a, b]); bool(k[0] == k[1])
    True
    """
    keys = []
    for v in _rows(vectors):
        v = np.asarray(v)
        if np.issubdtype(v.dtype, np.floating):
            if not np.all(np.isfinite(v)) or np.any(v != np.round(v)):
                raise ValueError("vectors must hold integer levels (quantised vectors)")
        v = v.astype(np.int64)
        eos = np.flatnonzero(v[:, 0] == macro.EOS_IDX)
        cut = np.ascontiguousarray(v[: eos[0]] if len(eos) else v)
        digest = hashlib.blake2b(cut.tobytes(), digest_size=8).digest()
        keys.append(int.from_bytes(digest, "little", signed=True))
    return torch.tensor(keys, dtype=torch.int64)


def novelty(generated: Vectors, reference: Vectors) -> Tensor:
    """The share of ``generated`` models not in ``reference``: scalar float64 (nan if none).

    >>> sol, eos, line = [4, *[-1] * 16], [3, *[-1] * 16], [0, 10, 20, *[-1] * 14]
    >>> novelty([np.array([sol, line, eos]), np.array([sol, eos])], [np.array([sol, eos])])
    tensor(0.5000, dtype=torch.float64)
    """
    return _novelty(vector_keys(generated), vector_keys(reference))


def uniqueness(generated: Vectors) -> Tensor:
    """The share of ``generated`` models that appear once among them: scalar float64.

    >>> sol, eos, line = [4, *[-1] * 16], [3, *[-1] * 16], [0, 10, 20, *[-1] * 14]
    >>> uniqueness([np.array([sol, eos]), np.array([sol, eos]), np.array([sol, line, eos])])
    tensor(0.3333, dtype=torch.float64)
    """
    return _uniqueness(vector_keys(generated))


def _novelty(keys: Tensor, reference_keys: Tensor) -> Tensor:
    if keys.numel() == 0:
        return torch.tensor(torch.nan, dtype=torch.float64)
    seen = torch.isin(keys, reference_keys.to(keys.device))
    return (~seen).to(torch.float64).mean()


def _uniqueness(keys: Tensor) -> Tensor:
    if keys.numel() == 0:
        return torch.tensor(torch.nan, dtype=torch.float64)
    _, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
    return (counts[inverse] == 1).to(torch.float64).mean()


class _GeneratedKeys(Metric):
    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("keys", default=[], dist_reduce_fx="cat")

    def update(self, generated: Vectors) -> None:
        """generated: (B, T, 17) padded vectors or a list of (N, 17)."""
        keys = vector_keys(generated)
        if keys.numel():
            self.keys.append(keys.to(self.device))

    def _keys(self) -> Tensor:
        return dim_zero_cat(self.keys) if len(self.keys) else torch.zeros(0, dtype=torch.int64)


class Novelty(_GeneratedKeys):
    """The share of generated models whose vector (after the EOS cut) is not in ``reference``
    (the training vectors: (M, 60, 17) padded or a list of (N, 17)). Scalar float64
    fraction; nan before any update."""

    def __init__(self, reference: Vectors, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.register_buffer("reference_keys", vector_keys(reference), persistent=False)

    def compute(self) -> Tensor:
        return _novelty(self._keys(), self.reference_keys)


class Uniqueness(_GeneratedKeys):
    """The share of generated models that no other generated model repeats (exact vectors
    after the EOS cut). Scalar float64 fraction; nan before any update."""

    def compute(self) -> Tensor:
        return _uniqueness(self._keys())


__all__ = ["Novelty", "Uniqueness", "novelty", "uniqueness", "vector_keys"]
