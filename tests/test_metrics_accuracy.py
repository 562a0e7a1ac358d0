"""ACC_cmd and ACC_param (deepcad_lit.metrics.accuracy / functional): hand-worked cases,
a plain numpy reference on random and real vectors, and the layout override."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro
from deepcad_lit.cad import read_vec
from deepcad_lit.metrics import CommandAccuracy, ParameterAccuracy
from deepcad_lit.metrics import functional as F


def row(cmd: int, **params: int) -> list[int]:
    """One (17,) row: the command, then the named parameters, -1 elsewhere."""
    out = [macro.PAD_VAL] * macro.N_COLS
    out[0] = cmd
    for name, value in params.items():
        out[macro.COL[name]] = value
    return out


def model(*rows: list[int], length: int = macro.MAX_TOTAL_LEN) -> np.ndarray:
    """Rows, EOS-padded to ``length``."""
    return macro.pad_vector(np.array(rows, dtype=np.int64), length)


def batch(*models: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.stack(models))


EXT = dict(theta=128, phi=128, gamma=128, p_x=128, p_y=128, p_z=128, s=64, e1=140, e2=128,
           b=macro.NEW_BODY, u=macro.ONE_SIDED)
SQUARE = [row(macro.SOL_IDX), row(macro.LINE_IDX, x=200, y=128),
          row(macro.LINE_IDX, x=200, y=200), row(macro.ARC_IDX, x=128, y=200, alpha=64, f=1),
          row(macro.LINE_IDX, x=128, y=128), row(macro.EXT_IDX, **EXT), row(macro.EOS_IDX)]


def scores(pred: torch.Tensor, gt: torch.Tensor, **kwargs) -> tuple[float, float]:
    cmd, par = CommandAccuracy(), ParameterAccuracy(**kwargs)
    cmd.update(pred, gt)
    par.update(pred, gt)
    return float(cmd.compute()), float(par.compute())


# --- a plain reference of format.md section 5, one model and one row at a time ----------

def reference_accuracies(pred: np.ndarray, gt: np.ndarray, tolerance: float = 3,
                         mask: np.ndarray = macro.CMD_ARGS_MASK,
                         discrete=macro.DISCRETE_ARGS) -> tuple[float, float]:
    cmd_scores, param_scores = [], []
    for p, g in zip(pred, gt):
        length = len(g)
        for i, c in enumerate(g[:, 0]):
            if c == macro.EOS_IDX:
                length = i
                break
        p = list(p[:length]) + [np.array(row(macro.EOS_IDX))] * max(0, length - len(p))
        if length:
            cmd_scores.append(np.mean([p[i][0] == g[i, 0] for i in range(length)]))
        hits = total = 0
        for i in range(length):
            c = g[i, 0]
            if c in (macro.SOL_IDX, macro.EOS_IDX) or p[i][0] != c:
                continue
            for j in np.flatnonzero(mask[c]):
                total += 1
                if j in discrete:
                    hits += int(p[i][1 + j] == g[i, 1 + j])
                else:
                    hits += int(abs(p[i][1 + j] - g[i, 1 + j]) < tolerance)
        if total:
            param_scores.append(hits / total)
    nan = float("nan")
    return (float(np.mean(cmd_scores)) if cmd_scores else nan,
            float(np.mean(param_scores)) if param_scores else nan)


def random_vectors(rng: np.random.Generator, n: int, rows: int = macro.MAX_TOTAL_LEN,
                   n_args: int = macro.N_ARGS, mask: np.ndarray = macro.CMD_ARGS_MASK
                   ) -> np.ndarray:
    """Random well-laid-out vectors: random commands (no EOS) up to a random length, then
    EOS; used parameters random levels, unused -1."""
    out = np.full((n, rows, 1 + n_args), macro.PAD_VAL, dtype=np.int64)
    out[:, :, 0] = macro.EOS_IDX
    commands = [c for c in range(mask.shape[0]) if c != macro.EOS_IDX]
    for k in range(n):
        length = int(rng.integers(0, rows))
        cmd = rng.choice(commands, size=length)
        out[k, :length, 0] = cmd
        args = rng.integers(0, 256, size=(length, n_args))
        out[k, :length, 1:] = np.where(mask[cmd], args, macro.PAD_VAL)
    return out


def perturb(rng: np.random.Generator, vectors: np.ndarray, n_commands: int = macro.N_COMMANDS
            ) -> np.ndarray:
    """A prediction: parameters moved by -4..4 levels, some commands changed, some models
    cut short or run on."""
    pred = vectors.copy()
    pred[..., 1:] += rng.integers(-4, 5, size=pred[..., 1:].shape)
    flip = rng.random(pred.shape[:2]) < 0.05
    pred[..., 0] = np.where(flip, rng.integers(0, n_commands, size=flip.shape), pred[..., 0])
    for k in range(len(pred)):
        if rng.random() < 0.2:
            pred[k, int(rng.integers(0, pred.shape[1])):, 0] = macro.EOS_IDX
    return pred


# --- hand-worked cases -------------------------------------------------------------------

def test_perfect_prediction_scores_one():
    gt = batch(model(*SQUARE))
    assert scores(gt, gt) == (1.0, 1.0)


def test_rows_after_the_first_eos_are_not_scored():
    gt = model(*SQUARE)
    pred = gt.copy()
    # After gt's EOS (row 6) the prediction may hold anything.
    pred[6:, 0] = macro.LINE_IDX
    pred[6:, 1:] = 7
    assert scores(batch(pred), batch(gt)) == (1.0, 1.0)
    # An unpadded ground truth that ends without EOS is scored over all its rows.
    gt_open = torch.as_tensor(gt[None, :6])
    assert scores(torch.as_tensor(pred[None, :6]), gt_open) == (1.0, 1.0)


def test_prediction_that_stops_early_loses_the_missing_rows():
    gt = model(*SQUARE)
    pred = gt.copy()
    pred[4:] = row(macro.EOS_IDX)        # stops after the arc: rows 4, 5 (Line, Ext) missed
    cmd, par = scores(batch(pred), batch(gt))
    assert cmd == pytest.approx(4 / 6)
    # The rows that still match (SOL, Line, Line, Arc) are all right.
    assert par == 1.0


def test_prediction_of_other_length_is_cut_or_padded_with_eos():
    gt = batch(model(*SQUARE))
    longer = torch.cat([gt, torch.full((1, 10, macro.N_COLS), 9)], dim=1)     # 70 rows
    assert scores(longer, gt) == (1.0, 1.0)
    shorter = gt[:, :4]                        # 4 rows: EOS-padded to 60, so rows 4, 5 miss
    assert scores(shorter, gt)[0] == pytest.approx(4 / 6)


def test_tolerance_boundary_two_is_right_three_is_wrong():
    gt = batch(model(row(macro.SOL_IDX), row(macro.LINE_IDX, x=100, y=100), row(macro.EOS_IDX)))
    for dx, dy, expected in [(2, -2, 1.0), (3, 0, 0.5), (-3, 3, 0.0), (2, 3, 0.5)]:
        pred = gt.clone()
        pred[0, 1, macro.COL["x"]] += dx
        pred[0, 1, macro.COL["y"]] += dy
        assert scores(pred, gt)[1] == expected, (dx, dy)
    pred = gt.clone()
    pred[0, 1, macro.COL["x"]] += 3
    assert scores(pred, gt, tolerance=4)[1] == 1.0


@pytest.mark.parametrize("name,cmd_row", [("f", 3), ("b", 5), ("u", 5)])
def test_discrete_parameters_must_match_exactly(name, cmd_row):
    gt = batch(model(*SQUARE))
    pred = gt.clone()
    pred[0, cmd_row, macro.COL[name]] += 1                  # within eta, but discrete
    n_used = int(macro.CMD_ARGS_MASK[int(gt[0, cmd_row, 0])].sum())
    n_scored = 2 + 2 + n_used + 2 + 11 if cmd_row == 3 else 2 + 2 + 4 + 2 + n_used
    assert scores(pred, gt)[1] == pytest.approx((n_scored - 1) / n_scored)
    # ... while a continuous neighbour moved by as much stays right.
    pred = gt.clone()
    pred[0, cmd_row, macro.COL["x" if cmd_row == 3 else "e1"]] += 1
    assert scores(pred, gt)[1] == 1.0


def test_unused_parameters_and_sol_rows_are_not_scored():
    gt = batch(model(*SQUARE))
    pred = gt.clone()
    pred[0, 0, 1:] = 99                                        # SOL row's parameters
    pred[0, 1, macro.COL["r"]] = 99                            # a line's unused radius
    pred[0, 5, macro.COL["x"]] = 99                            # the Ext row's unused x
    assert scores(pred, gt) == (1.0, 1.0)


def test_rows_with_another_command_are_not_scored_for_parameters():
    gt = batch(model(row(macro.SOL_IDX), row(macro.CIRCLE_IDX, x=128, y=128, r=50),
                     row(macro.SOL_IDX), row(macro.LINE_IDX, x=10, y=10), row(macro.EOS_IDX)))
    pred = gt.clone()
    pred[0, 1, 0] = macro.ARC_IDX                              # circle -> arc: not scored
    pred[0, 3, macro.COL["x"]] += 10                           # the line: 1 of 2 right
    cmd, par = scores(pred, gt)
    assert cmd == pytest.approx(3 / 4)
    assert par == pytest.approx(1 / 2)


def test_model_with_nothing_to_score_is_left_out():
    scored = model(row(macro.SOL_IDX), row(macro.LINE_IDX, x=10, y=10), row(macro.EOS_IDX))
    nothing = model(row(macro.SOL_IDX), row(macro.CIRCLE_IDX, x=1, y=1, r=1), row(macro.EOS_IDX))
    empty = model(row(macro.EOS_IDX))
    gt = batch(scored, nothing, empty)
    pred = gt.clone()
    pred[0, 1, macro.COL["x"]] += 5                            # model 0: ACC_param 1/2
    pred[1, 1, 0] = macro.LINE_IDX                             # model 1: no parameter scored
    per_cmd = F.command_accuracy_per_model(pred, gt)
    per_param = F.parameter_accuracy_per_model(pred, gt)
    assert per_cmd[:2].tolist() == [1.0, 0.5] and per_cmd[2].isnan()
    assert per_param[0] == 0.5 and per_param[1:].isnan().all()
    cmd, par = scores(pred, gt)
    assert cmd == pytest.approx(0.75)           # the empty model is left out, not a 0
    assert par == 0.5                           # models 1 and 2 are left out, not 0 or nan
    # Nothing scored at all: nan, not 0.
    only = CommandAccuracy()
    only.update(batch(empty), batch(empty))
    assert only.compute().isnan()


def test_accuracies_accumulate_as_a_mean_over_models_not_rows():
    short = model(row(macro.SOL_IDX), row(macro.LINE_IDX, x=10, y=10), row(macro.EOS_IDX))
    long = model(*SQUARE)
    pred_short = short.copy()
    pred_short[1, 0] = macro.ARC_IDX                           # 1 of 2 rows: 0.5
    metric = CommandAccuracy()
    metric.update(batch(pred_short), batch(short))
    metric.update(batch(long), batch(long))                    # 6 of 6 rows: 1.0
    assert float(metric.compute()) == pytest.approx(0.75)      # not 7 / 8
    metric.reset()
    metric.update(batch(long), batch(long))
    assert float(metric.compute()) == 1.0


def test_empty_batches_change_nothing():
    gt = batch(model(*SQUARE))
    metric = ParameterAccuracy()
    metric.update(gt[:0], gt[:0])
    metric.update(gt, gt)
    assert float(metric.compute()) == 1.0


def test_bad_input_is_a_clear_error():
    gt = batch(model(*SQUARE))
    with pytest.raises(ValueError, match="batch size or columns"):
        CommandAccuracy().update(gt[:, :, :10], gt)
    with pytest.raises(ValueError, match="vectors"):
        CommandAccuracy().update(gt[0], gt[0])
    bad = gt.clone()
    bad[0, 1, 0] = 9
    with pytest.raises(ValueError, match="model 0"):
        ParameterAccuracy().update(gt, bad)
    with pytest.raises(ValueError, match="tolerance"):
        ParameterAccuracy(tolerance=0)


def test_integer_dtypes_and_devices_of_the_inputs_are_accepted():
    gt = batch(model(*SQUARE))
    assert scores(gt.to(torch.int16), gt.to(torch.int32)) == (1.0, 1.0)


# --- against the plain reference -----------------------------------------------------------

def test_against_reference_on_random_vectors():
    rng = np.random.default_rng(0)
    gt = random_vectors(rng, 64)
    pred = perturb(rng, gt)
    expected = reference_accuracies(pred, gt)
    cmd, par = CommandAccuracy(), ParameterAccuracy()
    for k in range(0, 64, 16):                                # several updates
        cmd.update(torch.as_tensor(pred[k:k + 16]), torch.as_tensor(gt[k:k + 16]))
        par.update(torch.as_tensor(pred[k:k + 16]), torch.as_tensor(gt[k:k + 16]))
    assert float(cmd.compute()) == pytest.approx(expected[0], abs=1e-12)
    assert float(par.compute()) == pytest.approx(expected[1], abs=1e-12)
    assert 0.2 < expected[1] < 0.9 and 0.5 < expected[0] < 1     # the case is not trivial
    # Functional twins agree with the classes.
    assert float(F.command_accuracy(pred, gt)) == pytest.approx(expected[0], abs=1e-12)
    assert float(F.parameter_accuracy(pred, gt)) == pytest.approx(expected[1], abs=1e-12)


def test_against_reference_on_the_release_vectors(reference_dir):
    files = sorted((reference_dir / "cad_vec").glob("*.h5"))
    assert files
    gt = np.stack([macro.pad_vector(read_vec(f)) for f in files])
    assert scores(torch.as_tensor(gt), torch.as_tensor(gt)) == (1.0, 1.0)
    rng = np.random.default_rng(1)
    pred = perturb(rng, gt)
    pred[..., 1:] = np.where(gt[..., 1:] == macro.PAD_VAL, macro.PAD_VAL, pred[..., 1:])
    expected = reference_accuracies(pred, gt)
    cmd, par = scores(torch.as_tensor(pred), torch.as_tensor(gt))
    assert cmd == pytest.approx(expected[0], abs=1e-12)
    assert par == pytest.approx(expected[1], abs=1e-12)


def test_another_representations_layout_can_be_scored():
    # A made-up layout of 3 parameters: Line uses 0, 1; Arc uses 0, 1, 2 with 2 discrete;
    # Ext uses 2 only.
    mask = np.zeros((macro.N_COMMANDS, 3), dtype=bool)
    mask[macro.LINE_IDX, [0, 1]] = True
    mask[macro.ARC_IDX] = True
    mask[macro.EXT_IDX, 2] = True
    rng = np.random.default_rng(2)
    gt = random_vectors(rng, 32, rows=20, n_args=3, mask=mask)
    pred = perturb(rng, gt)
    expected = reference_accuracies(pred, gt, mask=mask, discrete=(2,))
    cmd, par = scores(torch.as_tensor(pred), torch.as_tensor(gt), cmd_args_mask=mask,
                      discrete_args=(2,))
    assert cmd == pytest.approx(expected[0], abs=1e-12)
    assert par == pytest.approx(expected[1], abs=1e-12)
    with pytest.raises(ValueError, match="does not fit"):
        ParameterAccuracy().update(torch.as_tensor(pred), torch.as_tensor(gt))
