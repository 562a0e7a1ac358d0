"""The Chamfer distance of shape autoencoding (format.md section 5) as torchmetrics metrics:
:class:`ChamferDistance` (the release's figures, over the models where both clouds exist) and
:class:`ChamferOverAll` (over all models, an invalid one counted as the worst)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from . import functional as F


class ChamferDistance(Metric):
    """Per-model Chamfer distances of predicted to ground-truth clouds, summarised.

    ``update(pred, target)`` with (B, N, 3) and (B, M, 3) float clouds (pair i is pred[i],
    target[i]; B may be 0), in the normalised [-1, 1] space, no centring, no scaling.
    ``compute()`` -> ``{"median", "mean", "trimmed_mean"}``, scalar tensors, unscaled (tables
    print x 10^3; the median is the headline); ``trimmed_mean`` follows
    ``scipy.stats.trim_mean(x, trim_proportion)``: 10 % cut from *each* end by default
    (see :func:`~deepcad_lit.metrics.functional.trimmed_mean`). nan for no models.
    ``backend``: see :func:`~deepcad_lit.metrics.functional.chamfer_distance`.

    >>> a = torch.tensor([[[0., 0, 0], [1, 0, 0]]]); b = torch.tensor([[[0., 0, 2]]])
    >>> metric = ChamferDistance(); metric.update(a, b); metric.compute()["median"]
    tensor(8.5000)
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, trim_proportion: float = 0.1, backend: str = "auto",
                 **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not 0 <= trim_proportion < 0.5:
            raise ValueError(f"trim_proportion must be in [0, 0.5), got {trim_proportion}")
        if backend not in F.BACKENDS:
            raise ValueError(f"backend must be one of {F.BACKENDS}, got {backend!r}")
        self.trim_proportion = trim_proportion
        self.backend = backend
        self.add_state("values", default=[], dist_reduce_fx="cat")

    def update(self, pred: Tensor, target: Tensor) -> None:
        """pred (B, N, 3), target (B, M, 3) float point clouds."""
        self.values.append(F.chamfer_distance(pred, target, backend=self.backend).to(self.dtype))

    def compute(self) -> dict[str, Tensor]:
        values = dim_zero_cat(self.values) if len(self.values) else torch.zeros(0, dtype=self.dtype)
        return F.chamfer_summary(values, self.trim_proportion)


class ChamferOverAll(Metric):
    """The Chamfer figures over *all* models, an invalid one included: the median with a
    model without a distance counted as +infinite, and the share of models within ``close``
    of their ground truth (the math: :func:`~deepcad_lit.metrics.functional.chamfer_over_all`).

    ``update(distances, present=None)`` with (B,) per-model Chamfer distances (unscaled, as
    :class:`ChamferDistance` gives them), nan -- or ``present`` False -- for a model that has
    none (its prediction is invalid). ``compute()`` -> ``{"median_all", "close_share"}``,
    scalar tensors: ``median_all`` is +inf when half or more models have no distance (the
    reports write null), both nan for no models.

    >>> metric = ChamferOverAll()
    >>> metric.update(torch.tensor([0.004, 0.03]))
    >>> metric.update(torch.tensor([0.01, 0.5]), present=torch.tensor([True, False]))
    >>> out = metric.compute(); out["median_all"], out["close_share"]
    (tensor(0.0200), tensor(0.5000, dtype=torch.float64))
    """

    is_differentiable = False
    higher_is_better = False        # of the median; close_share is better higher
    full_state_update = False

    def __init__(self, close: float = F.CLOSE_CD, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not close >= 0:
            raise ValueError(f"close must be a distance >= 0, got {close}")
        self.close = float(close)
        self.add_state("values", default=[], dist_reduce_fx="cat")

    def update(self, distances: Tensor, present: Tensor | None = None) -> None:
        """distances (B,) float, nan for a model without one; present (B,) bool or None."""
        values, missing = F._with_missing(distances, present)
        self.values.append(torch.where(missing, torch.full_like(values, torch.nan),
                                       values).to(self.dtype))

    def compute(self) -> dict[str, Tensor]:
        values = dim_zero_cat(self.values) if len(self.values) else torch.zeros(0, dtype=self.dtype)
        return F.chamfer_over_all(values, close=self.close)
