"""The ablation representations: contract, round trips on the real vectors, measured losses,
and decoding of arbitrary (prediction-like) arrays."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, CADSequence, macro as M
from deepcad_lit.cad.curves import Arc
from deepcad_lit.cad.plane import axes_from_angles
from deepcad_lit.cad.sequence import dequantize_angle, dequantize_sweep, dequantize_unit
from deepcad_lit.data.variants import (REPRESENTATIONS, ArcMidRepresentation, Representation,
                                       _loops, get_representation, measure_roundtrip)

from conftest import convert_vectors

LOSSLESS = ("ours", "rel", "trans", "regr")


@pytest.fixture(scope="module")
def real_vectors(deepcad_json_dir):
    """{id: release vector} of every 4th file of cad_json/0001 (those that convert)."""
    out = convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[::4])
    assert len(out) >= 300
    return out


@pytest.fixture(scope="module")
def all_real_vectors(deepcad_json_dir):
    """{id: release vector} of every file of cad_json/0001 that converts (1,409)."""
    out = convert_vectors(sorted(deepcad_json_dir.glob("*.json")))
    assert len(out) >= 1409
    return out


# --- the contract --------------------------------------------------------------------------

@pytest.mark.parametrize("name", REPRESENTATIONS)
def test_representation_contract(name):
    rep = get_representation(name)
    assert isinstance(rep, Representation) and rep.name == name
    assert len(rep.arg_names) == rep.n_args == len(set(rep.arg_names))
    assert rep.n_args == (M.N_ARGS + 2 if name == "trans" else M.N_ARGS)
    assert rep.cmd_args_mask.shape == (M.N_COMMANDS, rep.n_args) and rep.cmd_args_mask.dtype == bool
    assert not rep.cmd_args_mask[[M.SOL_IDX, M.EOS_IDX]].any()
    # The sketch/extrusion split of the release holds in every representation.
    assert rep.cmd_args_mask[M.EXT_IDX].sum() == M.N_ARGS_EXT + (2 if name == "trans" else 0)
    assert all(0 <= i < rep.n_args for i in rep.discrete_args)
    assert {rep.arg_names[i] for i in rep.discrete_args} == ({"b", "u"} if name == "arcmid" else {"f", "b", "u"})
    assert rep.quantized == (name != "regr")
    assert len(rep.arg_levels) == rep.n_args
    assert rep.arg_levels[rep.arg_index("b")] == len(M.EXTRUDE_OPERATIONS)
    restored = pickle.loads(pickle.dumps(rep))
    assert restored.name == name and np.array_equal(restored.cmd_args_mask, rep.cmd_args_mask)


def test_unknown_representation_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown representation 'alt'"):
        get_representation("alt")


# --- round trips on the real vectors -------------------------------------------------------

def _check_lossless(rep: Representation, real_vectors: dict) -> None:
    name = rep.name
    for key, vec in real_vectors.items():
        arr = rep.encode(vec)
        assert arr.shape == (len(vec), 1 + rep.n_args) and arr.dtype == rep.dtype, key
        np.testing.assert_array_equal(arr[:, 0], vec[:, 0], err_msg=key)
        used = rep.cmd_args_mask[vec[:, 0]]
        assert (arr[:, 1:][~used] == M.PAD_VAL).all(), key
        if rep.quantized:
            assert ((arr[:, 1:][used] >= 0) & (arr[:, 1:][used] < M.ARGS_DIM)).all(), key
        back = rep.decode(arr)
        assert back.dtype == np.int64
        np.testing.assert_array_equal(back, vec, err_msg=f"{name} {key}")


@pytest.mark.parametrize("name", LOSSLESS)
def test_lossless_representations_round_trip_real_vectors(real_vectors, name):
    rep = get_representation(name)
    _check_lossless(rep, real_vectors)
    report = measure_roundtrip(rep, real_vectors.values())
    assert report["changed_vectors"] == 0 and report["n_vectors"] == len(real_vectors)


@pytest.mark.slow
@pytest.mark.parametrize("name", LOSSLESS)
def test_lossless_representations_round_trip_every_real_vector(all_real_vectors, name):
    _check_lossless(get_representation(name), all_real_vectors)


@pytest.mark.parametrize("name", REPRESENTATIONS)
def test_padding_rides_along(real_vectors, name):
    rep = get_representation(name)
    for key in list(real_vectors)[::12]:
        vec = real_vectors[key]
        padded = M.pad_vector(vec)
        arr = rep.encode(padded)
        assert arr.shape == (M.MAX_TOTAL_LEN, 1 + rep.n_args)
        np.testing.assert_array_equal(rep.decode(arr), M.pad_vector(rep.decode(rep.encode(vec))))


def _arcmid_loss(real_vectors: dict) -> None:
    rep = get_representation("arcmid")
    arcs = changed = off3 = flips = 0
    for key, vec in real_vectors.items():
        back = rep.decode(rep.encode(vec))
        diff = back != vec
        # Only an arc's sweep can change: every other value comes back exactly.
        assert not diff[vec[:, 0] != M.ARC_IDX].any(), key
        assert not diff[:, [c for c in range(M.N_COLS) if c != M.COL["alpha"]]].any(), key
        is_arc = vec[:, 0] == M.ARC_IDX
        err = np.abs(back[is_arc, M.COL["alpha"]] - vec[is_arc, M.COL["alpha"]])
        arcs += int(is_arc.sum())
        changed += int((err > 0).sum())
        off3 += int((err >= 3).sum())
        flips += int((back[is_arc, M.COL["f"]] != vec[is_arc, M.COL["f"]]).sum())
        # Long chords have enough mid-point lattice to keep the sweep within 2 levels.
        for rows in _loops(vec[:, 0]):
            for k, i in enumerate(rows):
                if vec[i, 0] == M.ARC_IDX:
                    chord = np.hypot(*(vec[i, 1:3] - vec[rows[k - 1], 1:3]))
                    if chord >= 64:
                        assert abs(back[i, M.COL["alpha"]] - vec[i, M.COL["alpha"]]) <= 2, key
    report = measure_roundtrip(rep, real_vectors.values())
    print(f"\nAlt-ArcMid round trip: {changed}/{arcs} arcs change alpha, {off3} by >= 3 levels, "
          f"{flips} direction flips; {report['changed_vectors']}/{report['n_vectors']} vectors, "
          f"max level error {report['max_level_error']}")
    assert flips == 0
    assert set(report["changed_by_arg"]) <= {"alpha"}
    assert 0 < arcs


def test_arcmid_loss_is_measured_and_confined_to_arc_sweeps(real_vectors):
    _arcmid_loss(real_vectors)


@pytest.mark.slow
def test_arcmid_loss_on_every_real_vector(all_real_vectors):
    _arcmid_loss(all_real_vectors)


def test_arcmid_mid_point_lies_on_the_arc(real_vectors):
    rep = get_representation("arcmid")
    for key in list(real_vectors)[::3]:
        vec = real_vectors[key]
        arr = rep.encode(vec)
        for rows in _loops(vec[:, 0]):
            for k, i in enumerate(rows):
                if vec[i, 0] != M.ARC_IDX:
                    continue
                start = vec[rows[k - 1], 1:3].astype(float)
                arc = Arc.from_ends(start, vec[i, 1:3].astype(float),
                                    float(dequantize_sweep(vec[i, M.COL["alpha"]])), bool(vec[i, M.COL["f"]]))
                # rounding plus at most one level of snapping, per coordinate
                assert np.all(np.abs(arr[i, 3:5] - arc.mid) <= 1.5 + 1e-9), key


def test_sweep_and_direction_of_exact_arcs():
    quarter = ArcMidRepresentation.sweep_and_direction(
        np.array([1.0, 0.0]), np.array([np.sqrt(0.5), np.sqrt(0.5)]), np.array([0.0, 1.0]))
    assert quarter[0] == pytest.approx(np.pi / 2) and quarter[1] is True
    cw = ArcMidRepresentation.sweep_and_direction(
        np.array([-1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]))
    assert cw[0] == pytest.approx(np.pi) and cw[1] is False
    big = ArcMidRepresentation.sweep_and_direction(
        np.array([1.0, 0.0]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]))
    assert big[0] == pytest.approx(1.5 * np.pi) and big[1] is True


def test_rel_offsets_chain_through_the_profile(real_vectors):
    rep = get_representation("rel")
    for key in list(real_vectors)[::3]:
        vec = real_vectors[key]
        arr = rep.encode(vec)
        ref = np.array([M.PROFILE_CENTER, M.PROFILE_CENTER])
        for i, c in enumerate(vec[:, 0]):
            if c == M.EXT_IDX:
                ref = np.array([M.PROFILE_CENTER, M.PROFILE_CENTER])
            elif c in M.CURVE_COMMANDS:
                np.testing.assert_array_equal((arr[i, 1:3] - M.PROFILE_CENTER) % 256,
                                              (vec[i, 1:3] - ref) % 256, err_msg=key)
                ref = vec[i, 1:3]
        # alpha, f, r and the Ext rows are untouched
        np.testing.assert_array_equal(arr[:, 3:], vec[:, 3:], err_msg=key)


def test_trans_origin_lies_on_the_plane_normal_and_start_in_its_frame(real_vectors):
    rep = get_representation("trans")
    col = {n: 1 + i for i, n in enumerate(rep.arg_names)}
    step = 2.0 / M.ARGS_DIM
    for key in list(real_vectors)[::3]:
        vec = real_vectors[key]
        arr = rep.encode(vec)
        for i in np.flatnonzero(vec[:, 0] == M.EXT_IDX):
            n, x, y = axes_from_angles(*(float(a) for a in dequantize_angle(vec[i, [col["theta"], col["phi"], col["gamma"]]])))
            p = dequantize_unit(vec[i, [col["p_x"], col["p_y"], col["p_z"]]])
            o = dequantize_unit(arr[i, [col["p_x"], col["p_y"], col["p_z"]]])
            s = dequantize_unit(arr[i, [col["s_x"], col["s_y"]]])
            # o is the world origin's projection onto the plane, s the start in plane coordinates,
            # each within 1.5 levels (rounding plus the one-level search)
            assert np.all(np.abs(o - np.dot(p, n) * n) <= 1.5 * step + 1e-9), key
            assert np.all(np.abs(s - [np.dot(p, x), np.dot(p, y)]) <= 1.5 * step + 1e-9), key


def test_regr_is_float_in_the_unit_range_with_integer_discretes(real_vectors):
    rep = get_representation("regr")
    for key in list(real_vectors)[::3]:
        vec = real_vectors[key]
        arr = rep.encode(vec)
        assert arr.dtype == np.float32
        used = rep.cmd_args_mask[vec[:, 0]]
        args = arr[:, 1:]
        cont = used & ~rep.discrete_mask
        assert ((args[cont] >= -1) & (args[cont] < 1)).all()
        np.testing.assert_allclose(args[cont], vec[:, 1:][cont] / 128 - 1, atol=1e-6)
        disc = used & rep.discrete_mask
        np.testing.assert_array_equal(args[disc], vec[:, 1:][disc])


# --- decoding predictions -------------------------------------------------------------------

def _random_array(rep: Representation, rng: np.random.Generator, n: int = 60) -> np.ndarray:
    cmd = rng.integers(0, M.N_COMMANDS, size=n)
    if rep.quantized:
        args = rng.integers(-1, M.ARGS_DIM, size=(n, rep.n_args))
    else:
        args = rng.uniform(-1.5, 1.5, size=(n, rep.n_args)).astype(np.float32)
        args[:, list(rep.discrete_args)] = rng.integers(-1, 5, size=(n, len(rep.discrete_args)))
    return np.concatenate([cmd[:, None].astype(args.dtype), args], axis=1)


@pytest.mark.parametrize("name", REPRESENTATIONS)
def test_decode_takes_any_prediction(name):
    rep = get_representation(name)
    rng = np.random.default_rng(0)
    for _ in range(50):
        arr = _random_array(rep, rng)
        vec = rep.decode(arr)
        assert vec.shape == (len(arr), M.N_COLS) and vec.dtype == np.int64
        np.testing.assert_array_equal(vec[:, 0], np.rint(arr[:, 0]).astype(np.int64))
        used = M.CMD_ARGS_MASK[vec[:, 0]]
        assert (vec[:, 1:][~used] == M.PAD_VAL).all()
        if name != "ours":      # the derived values are always in range
            derived = {"rel": ["x", "y"], "trans": ["p_x", "p_y", "p_z"], "arcmid": ["alpha", "f"],
                       "regr": [n for n in M.PARAM_NAMES if M.ARG[n] not in M.DISCRETE_ARGS]}[name]
            cols = [M.ARG[n] for n in derived]
            sub = vec[:, 1:][:, cols][used[:, cols]]
            assert ((sub >= 0) & (sub < M.ARGS_DIM)).all()


@pytest.mark.parametrize("name", REPRESENTATIONS)
def test_decoded_real_vectors_still_decode_to_sequences(real_vectors, name):
    rep = get_representation(name)
    for key in list(real_vectors)[::6]:
        CADSequence.from_vector(rep.decode(rep.encode(real_vectors[key])), key)


def test_bad_shapes_are_format_errors():
    rep = get_representation("ours")
    with pytest.raises(CADFormatError):
        rep.encode(np.zeros((5, 16), dtype=np.int64))
    with pytest.raises(CADFormatError):
        get_representation("trans").decode(np.zeros((5, 17), dtype=np.int64))
    bad = np.zeros((3, 17), dtype=np.int64)
    bad[0, 0] = 9
    with pytest.raises(CADFormatError, match="command"):
        rep.decode(bad)
