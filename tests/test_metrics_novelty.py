"""Novelty and Uniqueness against brute-force pairwise comparison of real vectors."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro
from deepcad_lit.metrics import Novelty, Uniqueness
from deepcad_lit.metrics import novelty as novelty_module

from conftest import convert_vectors


def cut(v: np.ndarray) -> np.ndarray:
    eos = np.flatnonzero(v[:, 0] == macro.EOS_IDX)
    return v[: eos[0]] if len(eos) else v


def same(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = cut(a), cut(b)
    return a.shape == b.shape and bool(np.all(a == b))


def brute_novelty(gen, ref) -> float:
    return float(np.mean([not any(same(g, r) for r in ref) for g in gen]))


def brute_uniqueness(gen) -> float:
    return float(np.mean([sum(same(g, h) for h in gen) == 1 for g in gen]))


@pytest.fixture(scope="module")
def real(deepcad_json_dir) -> list[np.ndarray]:
    return list(convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:120]).values())


def test_doctests():
    assert doctest.testmod(novelty_module).failed == 0


def test_against_brute_force(real):
    rng = np.random.default_rng(0)
    train = real[:80]
    # generated: copies of training models (some padded to 60 rows, so only the EOS cut makes
    # them equal), new models, models drawn twice, and near copies (one level changed)
    gen = [train[i] for i in rng.choice(80, 15)]
    gen += [macro.pad_vector(train[i]) for i in rng.choice(80, 5)]
    gen += real[80:110] + real[100:105]
    for i in rng.choice(80, 6):
        near = train[i].copy()
        rows, cols = np.nonzero(near[:, 1:] >= 0)
        near[rows[0], cols[0] + 1] = (near[rows[0], cols[0] + 1] + 1) % 256
        gen.append(near)
    expected_n, expected_u = brute_novelty(gen, train), brute_uniqueness(gen)
    assert 0.3 < expected_n < 1 and 0.3 < expected_u < 1

    metric = Novelty(train)
    for start in range(0, len(gen), 7):               # several updates accumulate
        metric.update(gen[start:start + 7])
    assert float(metric.compute()) == pytest.approx(expected_n, abs=1e-12)
    unique = Uniqueness()
    unique.update(gen[:20])
    unique.update(gen[20:])
    assert float(unique.compute()) == pytest.approx(expected_u, abs=1e-12)

    padded = torch.as_tensor(np.stack([macro.pad_vector(g) for g in gen]))
    ref_padded = np.stack([macro.pad_vector(t) for t in train])
    metric = Novelty(ref_padded)
    metric.update(padded)
    assert float(metric.compute()) == pytest.approx(expected_n, abs=1e-12)


def test_edge_cases(real):
    assert float(Uniqueness().compute().isnan()) == 1.0
    metric = Novelty(real[:3])
    metric.update(real[:3])
    assert float(metric.compute()) == 0.0
    unique = Uniqueness()
    unique.update(real[:5])
    assert float(unique.compute()) == 1.0
    with pytest.raises(ValueError, match="expected"):
        Uniqueness().update([np.zeros((4, 9))])
