"""ACC_cmd and ACC_param (format.md section 5) as torchmetrics metrics.

Both take ``update(pred_vectors, gt_vectors)`` with (B, T, 1 + n_args) integer vectors -- the
release's (B, 60, 17), EOS-padded -- and ``compute()`` gives the mean over models of each
model's fraction, a scalar float64 tensor in [0, 1] (tables print it x 100). A model with
nothing to score is left out of the mean; with no model scored at all, compute is nan.
The math is :mod:`deepcad_lit.metrics.functional`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from . import functional as F


class CommandAccuracy(Metric):
    """ACC_cmd: per model, the share of the ground truth's rows before its first EOS whose
    command the prediction matches (the prediction cut, or EOS-padded, to the ground truth's
    rows); then the mean over models.

    >>> gt = torch.tensor([[[4] + [-1] * 16, [0] + [-1] * 16, [3] + [-1] * 16]])
    >>> pred = gt.clone(); pred[0, 1, 0] = 1
    >>> metric = CommandAccuracy(); metric.update(pred, gt); metric.update(gt, gt)
    >>> metric.compute()
    tensor(0.7500, dtype=torch.float64)
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("fraction_sum", default=torch.tensor(0.0, dtype=torch.float64),
                       dist_reduce_fx="sum")
        self.add_state("n_models", default=torch.tensor(0, dtype=torch.int64),
                       dist_reduce_fx="sum")

    def update(self, pred_vectors: Tensor, gt_vectors: Tensor) -> None:
        """pred_vectors (B, T', 1 + n_args), gt_vectors (B, T, 1 + n_args), integers."""
        per_model = F.command_accuracy_per_model(pred_vectors, gt_vectors)
        scored = ~per_model.isnan()
        self.fraction_sum += per_model[scored].sum().to(self.fraction_sum.device)
        self.n_models += scored.sum().to(self.n_models.device)

    def compute(self) -> Tensor:
        return self.fraction_sum / self.n_models


class ParameterAccuracy(Metric):
    """ACC_param: over the rows whose command matches (before the ground truth's first EOS,
    SOL and EOS excluded) and the parameters the ground truth's command uses, the share
    within ``|q_pred - q_gt| < tolerance`` levels, discrete parameters (f, b, u) by exact
    match; per model, then the mean over models (models with nothing to score left out).

    Args:
        tolerance: eta, in quantisation levels (the paper's 3).
        cmd_args_mask: (n_commands, n_args) bool, the parameters each command uses; default
            ``macro.CMD_ARGS_MASK`` (the release's 16 parameters). Pass another
            representation's mask to score its own layout.
        discrete_args: indices (among the n_args parameters) scored by exact match; default
            ``macro.DISCRETE_ARGS``.

    >>> from deepcad_lit.cad import macro
    >>> row = lambda cmd, **kw: [cmd] + [kw.get(n, -1) for n in macro.PARAM_NAMES]
    >>> gt = torch.tensor([[row(4), row(0, x=10, y=20), row(3)]])
    >>> pred = torch.tensor([[row(4), row(0, x=12, y=23), row(3)]])
    >>> metric = ParameterAccuracy(); metric.update(pred, gt); metric.compute()
    tensor(0.5000, dtype=torch.float64)
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, tolerance: float = F.DEFAULT_TOLERANCE, cmd_args_mask=None,
                 discrete_args: Sequence[int] | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not tolerance > 0:
            raise ValueError(f"tolerance must be positive, got {tolerance}")
        self.tolerance = tolerance
        self.cmd_args_mask = (None if cmd_args_mask is None
                              else torch.as_tensor(cmd_args_mask, dtype=torch.bool).clone())
        self.discrete_args = None if discrete_args is None else tuple(int(i) for i in discrete_args)
        self.add_state("fraction_sum", default=torch.tensor(0.0, dtype=torch.float64),
                       dist_reduce_fx="sum")
        self.add_state("n_models", default=torch.tensor(0, dtype=torch.int64),
                       dist_reduce_fx="sum")

    def update(self, pred_vectors: Tensor, gt_vectors: Tensor) -> None:
        """pred_vectors (B, T', 1 + n_args), gt_vectors (B, T, 1 + n_args), integers."""
        per_model = F.parameter_accuracy_per_model(pred_vectors, gt_vectors, self.tolerance,
                                                   self.cmd_args_mask, self.discrete_args)
        scored = ~per_model.isnan()
        self.fraction_sum += per_model[scored].sum().to(self.fraction_sum.device)
        self.n_models += scored.sum().to(self.n_models.device)

    def compute(self) -> Tensor:
        return self.fraction_sum / self.n_models
