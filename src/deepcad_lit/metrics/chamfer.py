"""The Chamfer distance of shape autoencoding (format.md section 5) as a torchmetrics metric."""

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
