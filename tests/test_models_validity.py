"""The differentiable command-rule validity (models/validity.py) against the rules it encodes:
the release's reading of a generated vector (generated_rows) and the decoder
(CADSequence.from_vector), on one-hot rows and, by enumeration, on soft ones; and the rules
decode (the most probable accepted commands) against an enumeration of every sequence."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from deepcad_lit.cad import CADFormatError, macro as M
from deepcad_lit.cad.sequence import CADSequence, generated_rows
from deepcad_lit.models.validity import rules_commands, syntax_nll, syntax_valid_probability


def vector_of(commands) -> np.ndarray:
    """An (N, 17) vector with these commands and parameters in range (so only the commands
    decide whether it decodes)."""
    vec = np.full((len(commands), M.N_COLS), M.PAD_VAL, dtype=np.int64)
    vec[:, 0] = commands
    for i, cmd in enumerate(commands):
        used = np.flatnonzero(M.CMD_ARGS_MASK[cmd]) + 1
        vec[i, used] = 100 + i
        if cmd == M.ARC_IDX:
            vec[i, M.COL["f"]] = 1
        if cmd == M.EXT_IDX:
            vec[i, M.COL["b"]] = i % 4
            vec[i, M.COL["u"]] = i % 3
    return vec


def rules_accept(commands) -> bool:
    """What the release's reading and the decoder say of these commands: the vector decodes
    into at least one extrusion."""
    try:
        seq = CADSequence.from_vector(generated_rows(vector_of(commands), "release"))
    except CADFormatError:
        return False
    return len(seq.extrudes) > 0


def one_hot(commands) -> torch.Tensor:
    return torch.nn.functional.one_hot(torch.tensor(commands), M.N_COMMANDS).double()[None]


L, A, C, E, S, X = (M.LINE_IDX, M.ARC_IDX, M.CIRCLE_IDX, M.EOS_IDX, M.SOL_IDX, M.EXT_IDX)


@pytest.mark.parametrize("commands, valid", [
    ([S, L, L, L, X, E], True),
    ([S, C, X, S, L, A, L, X, E], True),
    ([S, L, L, S, X, E], True),                 # an empty last loop is dropped
    ([S, S, C, X, E], True),                    # so is an empty first one
    ([S, C, X, L, L, E], True),                 # rows after the last Ext are ignored
    ([S, C, X, S, C, L, E], True),              # even a broken dangling sketch
    ([S, C, X], True),                          # no EOS: every row is read
    ([L, L, X, E], False),                      # a segment that does not start with SOL
    ([S, C, X, C, X, E], False),
    ([S, C, L, X, E], False),                   # a circle inside a loop of other curves
    ([S, L, C, X, E], False),
    ([S, C, C, X, E], False),
    ([S, X, E], False),                         # an empty profile
    ([S, S, X, E], False),
    ([X, E], False),
    ([S, L, L, E], False),                      # no extrusion
    ([E, S, C, X], False),                      # the rows end at the first EOS
])
def test_one_hot_rows_give_the_rules_verdict(commands, valid):
    assert rules_accept(commands) is valid
    assert float(syntax_valid_probability(one_hot(commands))[0]) == (1.0 if valid else 0.0)


def test_random_command_sequences_agree_with_the_rules():
    """Sequences drawn near the grammar (valid ones with random edits), both verdicts
    common: the probability of one-hot rows is exactly the rules' verdict."""
    rng = np.random.default_rng(0)
    verdicts = []
    for _ in range(400):
        commands = []
        for _ in range(rng.integers(1, 4)):
            commands += [S] + ([C] if rng.random() < 0.4 else [L] * int(rng.integers(1, 5)))
            if rng.random() < 0.3:
                commands += [S, C]
            commands += [X]
        commands += [E] * int(rng.integers(0, 3))
        for _ in range(rng.integers(0, 3)):      # edits: replace a row's command
            commands[rng.integers(len(commands))] = int(rng.integers(M.N_COMMANDS))
        expected = rules_accept(commands)
        verdicts.append(expected)
        assert float(syntax_valid_probability(one_hot(commands))[0]) == float(expected), commands
    assert 0.2 < np.mean(verdicts) < 0.8


def test_soft_rows_give_the_probability_of_a_valid_draw():
    """For 5 rows, P(valid) of independent rows is the sum over all 6^5 sequences of their
    probability times the rules' verdict."""
    torch.manual_seed(0)
    probs = torch.softmax(torch.randn(3, 5, M.N_COMMANDS, dtype=torch.float64) * 2, dim=-1)
    accepted = [seq for seq in itertools.product(range(M.N_COMMANDS), repeat=5)
                if rules_accept(list(seq))]
    assert 0 < len(accepted) < M.N_COMMANDS ** 5
    index = torch.tensor(accepted)                               # (K, 5)
    rows = torch.arange(5)
    expected = torch.stack([p[rows, index].prod(-1).sum() for p in probs])
    assert torch.allclose(syntax_valid_probability(probs), expected, atol=1e-12)


def test_the_loss_is_finite_and_its_gradient_raises_the_probability():
    torch.manual_seed(1)
    logits = torch.randn(8, M.MAX_TOTAL_LEN, M.N_COMMANDS, requires_grad=True)
    loss = syntax_nll(logits)
    assert loss.shape == (8,) and torch.isfinite(loss).all()
    loss.mean().backward()
    with torch.no_grad():
        after = syntax_nll(logits - 1.0 * logits.grad)
    assert float(after.mean()) < float(loss.detach().mean())


def test_a_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="expected"):
        syntax_valid_probability(torch.ones(2, 60, 5))


def _padded(seq) -> bool:
    """EOS after the first EOS, and an Ext the last row before it (what the rules decode
    writes: no dangling sketch)."""
    seq = list(seq)
    end = seq.index(E) if E in seq else len(seq)
    return all(c == E for c in seq[end:]) and end > 0 and seq[end - 1] == X


@pytest.mark.parametrize("length", [4, 5, 6])
def test_the_rules_decode_is_the_most_probable_accepted_sequence(length):
    """Against all 6^L sequences: the decode is accepted by the release's reading, ends in
    an Ext, is EOS-padded, and no such sequence scores higher (random logits, most argmaxes
    broken)."""
    accepted = [seq for seq in itertools.product(range(M.N_COMMANDS), repeat=length)
                if _padded(seq) and rules_accept(list(seq))]
    index = torch.tensor(accepted)                                # (K, L)
    rows = torch.arange(length)
    logits = torch.randn(20, length, M.N_COMMANDS, dtype=torch.float64,
                         generator=torch.Generator().manual_seed(length)) * 3
    got = rules_commands(logits)
    logp = torch.log_softmax(logits, -1)
    broken = 0
    for b in range(len(logits)):
        seq = got[b].tolist()
        assert rules_accept(seq) and _padded(seq), seq
        best = logp[b][rows, index].sum(-1).max()
        assert float(logp[b][rows, got[b]].sum()) == pytest.approx(float(best), abs=1e-9)
        broken += not rules_accept(logits[b].argmax(-1).tolist())
    assert broken >= 5                                            # the test can fail


def test_the_rules_decode_keeps_an_accepted_argmax():
    """Where the argmax passes the rules and is EOS-padded, the decode is the argmax."""
    good = [S, C, X, S, L, L, L, X, E, E, E]
    logits = torch.nn.functional.one_hot(torch.tensor(good), M.N_COMMANDS).float()[None] * 4
    logits = logits + 0.1 * torch.randn(logits.shape, generator=torch.Generator().manual_seed(0))
    assert rules_commands(logits)[0].tolist() == good
    # an argmax broken only after its first EOS: the padding is made EOS, the rest kept
    junk = torch.nn.functional.one_hot(torch.tensor(good[:9] + [S, X]), M.N_COMMANDS).float()
    junk = junk[None] * 4
    junk[0, 9:, E] = 3.0                          # EOS second in the rows after the first EOS
    assert rules_commands(junk)[0].tolist() == good
    # a dangling sketch after the last Ext (which the release drops): made EOS where that
    # costs less than closing it with an Ext
    dangling = torch.nn.functional.one_hot(torch.tensor(good[:8] + [S, L, E]),
                                           M.N_COMMANDS).float()[None] * 4
    dangling[0, 8:10, E] = 3.0
    assert rules_commands(dangling)[0].tolist() == good


def test_the_rules_decode_mends_a_segment_without_sol():
    """The argmax [L, L, L, X, E, E] breaks the first rule (a segment starts with SOL); the
    decode makes row 0 a SOL, its second choice, and keeps every other row's first choice."""
    probs = torch.full((1, 6, M.N_COMMANDS), 0.01)
    for t, (c, p) in enumerate([(L, 0.8), (L, 0.9), (L, 0.5), (X, 0.9), (E, 0.9), (E, 0.9)]):
        probs[0, t, c] = p
    probs[0, 0, S] = 0.1
    probs[0, 2, S] = 0.4
    assert not rules_accept(probs[0].argmax(-1).tolist())
    assert rules_commands(probs.log())[0].tolist() == [S, L, L, X, E, E]


def test_the_rules_decode_refuses_a_wrong_shape():
    with pytest.raises(ValueError, match="expected"):
        rules_commands(torch.ones(2, 60, 5))
