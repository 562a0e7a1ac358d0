"""Ours+Aug mixing: pairs, limits, the 50% draw, and how many mixes still build a solid."""

from __future__ import annotations

import pickle
from collections import Counter

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, CADSequence, InvalidSolidError, macro as M
from deepcad_lit.data.augment import Augmenter, augment_vector, join_pairs, mix_pairs, split_pairs

from conftest import convert_vectors


@pytest.fixture(scope="module")
def real_vectors(deepcad_json_dir):
    """Every 3rd file of cad_json/0001 that converts."""
    return convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[::3])


@pytest.fixture(scope="module")
def multi(real_vectors):
    out = [v for v in real_vectors.values() if len(split_pairs(v)) >= 2]
    assert len(out) >= 100
    return out


def _pair(n_lines: int, operation: int = M.NEW_BODY, level: int = 100) -> np.ndarray:
    """A synthetic pair: SOL, n lines, Ext (only the layout matters to the mixing)."""
    rows = [np.full(M.N_COLS, M.PAD_VAL)]
    rows[0][0] = M.SOL_IDX
    for k in range(n_lines):
        r = np.full(M.N_COLS, M.PAD_VAL)
        r[0], r[M.COL["x"]], r[M.COL["y"]] = M.LINE_IDX, (level + 7 * k) % 256, level
        rows.append(r)
    ext = np.full(M.N_COLS, M.PAD_VAL)
    ext[0] = M.EXT_IDX
    ext[1 + M.N_ARGS_SKETCH:] = level
    ext[M.COL["b"]], ext[M.COL["u"]] = operation, M.ONE_SIDED
    rows.append(ext)
    return np.stack(rows).astype(np.int64)


def _is_pair_of(pair: np.ndarray, pairs: list[np.ndarray]) -> bool:
    return any(p.shape == pair.shape and np.array_equal(p, pair) for p in pairs)


# --- pairs -----------------------------------------------------------------------------------

def test_pairs_split_and_join_back(real_vectors):
    for key, vec in real_vectors.items():
        pairs = split_pairs(vec)
        assert len(pairs) == int((vec[:, 0] == M.EXT_IDX).sum())
        for p in pairs:
            assert p[0, 0] == M.SOL_IDX and p[-1, 0] == M.EXT_IDX
            assert (p[:-1, 0] != M.EXT_IDX).all()
        np.testing.assert_array_equal(join_pairs(pairs), vec, err_msg=key)
        assert len(split_pairs(M.pad_vector(vec))) == len(pairs)


def test_malformed_vectors_are_format_errors():
    trailing = np.concatenate([_pair(3), _pair(2)[:-1], M.eos_row()[None]])
    with pytest.raises(CADFormatError, match="after the last extrusion"):
        split_pairs(trailing)
    no_sol = np.concatenate([_pair(3)[1:], M.eos_row()[None]])
    with pytest.raises(CADFormatError, match="SOL"):
        split_pairs(no_sol)


# --- the mix ---------------------------------------------------------------------------------

def test_mixes_of_real_models_swap_whole_pairs_within_the_limits(multi):
    rng = np.random.default_rng(0)
    n_mixed = 0
    for _ in range(300):
        i, j = rng.choice(len(multi), size=2, replace=False)
        vec, other = multi[i], multi[j]
        out = mix_pairs(vec, other, rng)
        if out is None:
            continue
        n_mixed += 1
        a, b, got = split_pairs(vec), split_pairs(other), split_pairs(out)
        assert len(got) == len(a) <= M.MAX_N_EXT
        assert len(out) <= M.MAX_TOTAL_LEN and out[-1, 0] == M.EOS_IDX
        assert (out[:-1, 0] != M.EOS_IDX).all()
        kept = [np.array_equal(g, p) for g, p in zip(got, a)]
        swapped = [not k for k in kept]
        assert any(kept) and any(swapped)
        assert all(_is_pair_of(g, b) for g, s in zip(got, swapped) if s)
        if swapped[0]:
            assert int(got[0][-1, M.COL["b"]]) not in (M.CUT, M.INTERSECT)
        CADSequence.from_vector(out)            # still decodes
    assert n_mixed >= 250


def test_single_pair_models_take_no_part(real_vectors, multi):
    single = next(v for v in real_vectors.values() if len(split_pairs(v)) == 1)
    rng = np.random.default_rng(1)
    assert mix_pairs(single, multi[0], rng) is None
    assert mix_pairs(multi[0], single, rng) is None
    np.testing.assert_array_equal(augment_vector(single, multi[0], rng), single)
    np.testing.assert_array_equal(augment_vector(multi[0], single, rng), multi[0])
    np.testing.assert_array_equal(augment_vector(M.pad_vector(multi[0]), single, rng), multi[0])


def test_a_mix_that_cannot_fit_leaves_the_model_alone():
    vec = join_pairs([_pair(38), _pair(15)])              # 40 + 17 + EOS = 58 rows
    other = join_pairs([_pair(44, level=50), _pair(44, level=60)])   # 46-row pairs never fit
    rng = np.random.default_rng(2)
    for _ in range(20):
        assert mix_pairs(vec, other, rng) is None
        np.testing.assert_array_equal(augment_vector(vec, other, rng), vec)
    fits = join_pairs([_pair(30, level=50), _pair(30, level=60)])     # 32 rows: only in place of the 40
    for _ in range(20):
        out = mix_pairs(vec, fits, rng)
        assert out is not None and len(out) == 32 + 17 + 1
        np.testing.assert_array_equal(split_pairs(out)[1], _pair(15))


def test_a_cut_never_moves_first():
    vec = join_pairs([_pair(3), _pair(4, M.JOIN)])
    other = join_pairs([_pair(5, M.CUT, 10), _pair(6, M.INTERSECT, 20)])
    rng = np.random.default_rng(3)
    for _ in range(50):
        out = mix_pairs(vec, other, rng)
        assert out is not None
        np.testing.assert_array_equal(split_pairs(out)[0], _pair(3))


# --- the dataset step ------------------------------------------------------------------------

def test_augmenter_mixes_half_of_the_multi_pair_draws(multi):
    aug = Augmenter(p=0.5)
    rng = np.random.default_rng(4)
    others = iter(multi * 10)
    n, mixed = 400, 0
    for k in range(n):
        vec = multi[k % len(multi)]
        out = aug(vec, lambda: next(others), rng)
        mixed += not (out.shape == vec.shape and np.array_equal(out, vec))
    assert 0.4 * n < mixed < 0.6 * n


def test_augmenter_never_draws_another_when_it_will_not_mix(real_vectors, multi):
    single = next(v for v in real_vectors.values() if len(split_pairs(v)) == 1)

    def fail():
        raise AssertionError("sample_other called")

    rng = np.random.default_rng(5)
    for _ in range(20):
        np.testing.assert_array_equal(Augmenter(p=1.0)(single, fail, rng), single)
        np.testing.assert_array_equal(Augmenter(p=0.0)(multi[0], fail, rng), multi[0])
    calls = []

    def single_other():
        calls.append(1)
        return single

    out = Augmenter(p=1.0, max_draws=3)(multi[0], single_other, rng)
    assert len(calls) == 3 and np.array_equal(out, multi[0])


def test_augmenter_is_picklable_and_reproducible(multi):
    aug = pickle.loads(pickle.dumps(Augmenter(p=0.7, max_draws=2)))
    assert (aug.p, aug.max_draws) == (0.7, 2)

    def run(seed):
        rng = np.random.default_rng(seed)
        pool = iter(multi[::-1] * 3)
        return [aug(v, lambda: next(pool), rng) for v in multi[:30]]

    for x, y in zip(run(7), run(7)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError):
        Augmenter(p=1.5)


# --- validity of the mixes -------------------------------------------------------------------

def _valid_share(multi: list[np.ndarray], n: int, seed: int) -> tuple[float, Counter]:
    from deepcad_lit.cad.solid import build_solid, failure_kind
    rng = np.random.default_rng(seed)
    outcomes: Counter = Counter()
    while sum(outcomes.values()) < n:
        i, j = rng.choice(len(multi), size=2, replace=False)
        out = mix_pairs(multi[i], multi[j], rng)
        if out is None:
            continue
        try:
            build_solid(out)
            outcomes["valid"] += 1
        except (InvalidSolidError, CADFormatError) as e:
            outcomes[failure_kind(e)] += 1
    return outcomes["valid"] / n, outcomes


def test_most_mixes_build_a_solid(multi):
    share, outcomes = _valid_share(multi, 40, seed=11)
    print(f"\nOurs+Aug: {share:.1%} of 40 mixes build a valid solid {dict(outcomes)}")
    assert share >= 0.85


@pytest.mark.slow
def test_most_of_1000_mixes_build_a_solid(deepcad_json_dir):
    from deepcad_lit.cad.solid import build_solid
    vecs = convert_vectors(sorted(deepcad_json_dir.glob("*.json")))
    multi = [v for v in vecs.values() if len(split_pairs(v)) >= 2]
    base = 0
    for v in multi:
        try:
            build_solid(v)
            base += 1
        except (InvalidSolidError, CADFormatError):
            pass
    share, outcomes = _valid_share(multi, 1000, seed=12)
    print(f"\nOurs+Aug: {share:.1%} of 1000 mixes build a valid solid {dict(outcomes)}; "
          f"the {len(multi)} multi-pair originals: {base / len(multi):.1%}")
    assert share >= 0.9
