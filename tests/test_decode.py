"""The validity-aware decode (``decode.mode=valid``): its candidates are the argmax and then
vectors valid in the format, in order of probability; on a checkpoint it keeps every argmax
that builds and never does worse than the argmax on validity."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro as M
from deepcad_lit.lit.decoding import (_k_best_subsets, decode_candidates, decode_rules,
                                      format_errors)
from deepcad_lit.models.validity import syntax_valid_probability

from test_lit_autoencoder import make_module
from test_protocol import trained_ae, trained_ae_longer  # noqa: F401 (fixtures)
from test_train_cli import procedural_root  # noqa: F401 (fixture)


def test_subsets_come_in_order_of_their_cost():
    rng = np.random.default_rng(0)
    costs = sorted(rng.uniform(0, 1, 7).tolist())
    got = [c for c, _ in _k_best_subsets(costs, 200)]
    every = sorted(sum(costs[i] for i in s) for n in range(1, 8)
                   for s in itertools.combinations(range(7), n))
    assert got == pytest.approx(every)                          # all 127, cheapest first
    subsets = [s for _, s in _k_best_subsets(costs, 200)]
    assert len(set(subsets)) == 127
    assert [c for c, _ in _k_best_subsets(costs, 5)] == pytest.approx(every[:5])


@pytest.mark.parametrize("representation", ["ours", "rel", "trans", "arcmid"])
def test_candidates_are_the_argmax_then_vectors_valid_in_the_format(representation):
    module = make_module(representation, seed=1).eval()
    z = torch.tanh(torch.randn(3, module.net.bottleneck.out_features,
                               generator=torch.Generator().manual_seed(2)))
    rows = torch.zeros(3, M.MAX_TOTAL_LEN, dtype=torch.bool)
    rows[:, :12] = True                                  # the rows that count
    cands, counts = decode_candidates(module, z, 6, rows)
    assert cands.shape == (3, 6, M.MAX_TOTAL_LEN, M.N_COLS)
    assert torch.equal(cands[:, 0], module.decode_vectors(z))      # the argmax, unchanged
    for b in range(3):
        n = int(counts[b])
        assert n == 6                                   # an untrained net: doubts enough
        inside = cands[b, :n, :12].reshape(n, -1)
        assert len({tuple(r.tolist()) for r in inside}) == n       # distinct where it counts
        for r in range(1, n):
            assert format_errors(cands[b, r].numpy()) == [], (representation, b, r)
            # changes only inside the rows that count
            assert torch.equal(cands[b, r, 12:], cands[b, 1, 12:])


@pytest.mark.parametrize("representation", ["ours", "rel", "trans", "arcmid", "regr"])
def test_the_rules_decode_passes_the_rules_and_keeps_the_rows_it_need_not_change(
        representation):
    """An untrained network's argmax mostly breaks the command rules; the rules decode of the
    same z passes them (and, quantised, is valid in the format), and where the argmax row has
    the command the decode chose, before its first EOS, and every parameter at a level the
    format allows, the row is unchanged."""
    module = make_module(representation, seed=3).eval()
    z = torch.tanh(torch.randn(16, module.net.bottleneck.out_features,
                               generator=torch.Generator().manual_seed(4)))
    argmax, rules = module.decode_vectors(z), module.decode_vectors(z, "rules")
    assert torch.equal(rules, decode_rules(module, z))
    assert rules.shape == argmax.shape == (16, M.MAX_TOTAL_LEN, M.N_COLS)

    def passes(v):
        return syntax_valid_probability(torch.nn.functional.one_hot(v[..., 0], M.N_COMMANDS)
                                        .double())
    assert float(passes(argmax).sum()) < 16                      # the test can fail
    assert torch.equal(passes(rules), torch.ones(16, dtype=torch.float64))
    if representation != "regr":
        for vec in rules.numpy():
            assert format_errors(vec) == []
    same_cmd = rules[..., 0] == argmax[..., 0]
    first_eos = (rules[..., 0] == M.EOS_IDX).long().cumsum(1) == 0
    keep = same_cmd & first_eos
    if module.net.quantized:       # and every used parameter's argmax a level it may take
        with torch.no_grad():
            classes = module.net.args_logits(module.net.decode_hidden(z)).argmax(-1)
        used = module.loss.cmd_args_mask[argmax[..., 0]]
        levels = torch.tensor(module.representation.arg_levels)
        keep &= ~(used & ((classes < 1) | (classes > levels))).any(-1)
    assert keep.sum() > 0
    if representation in ("ours", "regr"):       # rows decode apart from the others
        assert torch.equal(rules[keep], argmax[keep])
    with pytest.raises(ValueError, match="decode='beam'"):
        module.decode_vectors(z, "beam")


def test_format_errors_names_what_is_wrong():
    row = np.full((2, M.N_COLS), M.PAD_VAL)
    row[0, 0], row[0, M.COL["x"]], row[0, M.COL["y"]] = M.LINE_IDX, 300, 5
    row[1, 0], row[1, M.COL["r"]] = M.EOS_IDX, 7
    assert format_errors(row) == ["row 0: x = 300 outside 0..255", "row 1: unused r = 7, not -1"]
    assert format_errors(np.array([[9] + [-1] * 16])) == ["row 0: command 9"]


def test_a_regression_network_has_no_candidates():
    module = make_module("regr").eval()
    with pytest.raises(ValueError, match="quantised"):
        decode_candidates(module, torch.zeros(1, module.net.bottleneck.out_features), 4)


@pytest.mark.parametrize("checkpoint", ["trained_ae",
                                        pytest.param("trained_ae_longer", marks=pytest.mark.slow)])
def test_valid_decode_never_does_worse_than_the_argmax(checkpoint, request, tmp_path):
    """One checkpoint, both decodes of its test split, scored by the release protocol: every
    argmax that builds is kept as it is; no model valid under the argmax is invalid under the
    valid decode; a model whose argmax does not build gets the first candidate that does,
    valid in the format; the files say which; a rerun resumes, another decode redoes.
    (Measured: after 48 steps the argmax builds none of the 24, the valid decode 2.)"""
    from deepcad_lit.data.datamodule import CADDataModule
    from deepcad_lit.data.results import load_predictions
    from deepcad_lit.lit import CADAutoencoder
    from deepcad_lit.runs.tables import table_line
    from deepcad_lit.tasks.evaluate_ae import evaluate_predictions
    from deepcad_lit.tasks.reconstruct import Decode, reconstruct

    root, _, ckpt = request.getfixturevalue(checkpoint)
    model = CADAutoencoder.load_from_checkpoint(ckpt, map_location="cpu")
    dm = CADDataModule(root=str(root), batch_size=8, num_workers=0)
    cache = tmp_path / "clouds"
    valid = Decode(mode="valid", candidates=8, workers=2, cache_dir=str(cache))
    plain = reconstruct(model, dm, tmp_path / "argmax", progress=False)
    chosen = reconstruct(model, dm, tmp_path / "valid", progress=False, decode=valid)
    assert chosen["decode"] == "valid" and chosen["written"] == plain["written"] > 0
    scores = {}
    for name in ("argmax", "valid"):
        preds, unreadable = load_predictions(tmp_path / name)
        assert not unreadable
        report = evaluate_predictions(preds, gt_points="vec", workers=2, cache_dir=cache)
        scores[name] = ({p.id: p for p in preds}, {r["id"]: r for r in report["rows"]},
                        report["summary"])
    (a_preds, a_rows, a), (v_preds, v_rows, v) = scores["argmax"], scores["valid"]
    print(f"invalid: argmax {a['invalid']}, valid decode {v['invalid']} of {a['models']}; "
          f"kept the argmax {chosen['kept_argmax']}, another candidate {chosen['kept_other']}, "
          f"none that builds {chosen['kept_none']}")
    assert v["invalid"] <= a["invalid"]
    assert chosen["kept_argmax"] + chosen["kept_other"] + chosen["kept_none"] == a["models"]
    assert v["models"] - v["invalid"] == chosen["kept_argmax"] + chosen["kept_other"]
    assert v["decode"] == "valid" and table_line("Ours", v).startswith(
        "| Ours (release protocol, valid decode) |")
    for mid, pred in v_preds.items():
        candidate = int(pred.attrs["candidate"])
        assert pred.decode == "valid" and pred.attrs["protocol"] == "release"
        if a_rows[mid]["valid"]:
            assert candidate == 0
        if candidate <= 0:                                   # the argmax, kept as it is
            np.testing.assert_array_equal(pred.out_vec, a_preds[mid].out_vec)
        else:
            assert v_rows[mid]["valid"] and not a_rows[mid]["valid"]
            assert format_errors(pred.out_vec) == []
        assert v_rows[mid]["valid"] == (candidate >= 0)
    again = reconstruct(model, dm, tmp_path / "valid", progress=False, decode=valid)
    assert (again["written"], again["skipped"]) == (0, chosen["written"])
    redo = reconstruct(model, dm, tmp_path / "valid", progress=False)        # argmax now
    assert (redo["written"], redo["skipped"]) == (chosen["written"], 0)


def test_first_valid_keeps_the_first_candidate_that_builds(reference_dir):
    """Hand-made candidates through the fault-isolated workers: a model whose first candidate
    builds keeps it; one whose first two do not (a segment that does not start with SOL, a
    zero extent) gets its third; one with none that builds gets -1 and the last reason."""
    from deepcad_lit.cad import read_vec
    from deepcad_lit.runs.reconstruction import Decode, first_valid

    good = M.pad_vector(read_vec(sorted((reference_dir / "cad_vec").glob("*.h5"))[0]))
    n = int(np.flatnonzero(good[:, 0] == M.EOS_IDX)[0])
    no_sol = good.copy()
    no_sol[0] = no_sol[n - 1]                          # starts with its Ext row
    flat = good.copy()
    ext = flat[:, 0] == M.EXT_IDX
    flat[ext, M.COL["e1"]] = flat[ext, M.COL["e2"]] = M.ARGS_DIM // 2
    flat[ext, M.COL["u"]] = M.ONE_SIDED
    candidates = np.stack([[good, flat, flat], [no_sol, flat, good], [no_sol, flat, flat]])
    chosen, reasons = first_valid(candidates, np.array([3, 3, 2]), [n, n, n],
                                  Decode(mode="valid", workers=2))
    assert chosen.tolist() == [0, 2, -1]
    assert reasons[:2] == ["", ""] and reasons[2].startswith("degenerate extrusion")
