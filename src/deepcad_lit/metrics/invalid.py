"""The invalid ratio (format.md section 5): the share of predictions for which no solid or
no point cloud could be made."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric


class InvalidRatio(Metric):
    """The share of invalid predictions, a scalar float64 fraction in [0, 1] (tables: x 100;
    nan before any prediction is counted).

    ``update(valid)`` with a (B,) bool tensor (True: a solid and a point cloud were made),
    or ``update(n_invalid=k, n_total=n)`` with counts.

    >>> metric = InvalidRatio()
    >>> metric.update(torch.tensor([True, False, True, True]))
    >>> metric.update(n_invalid=1, n_total=4)
    >>> metric.compute()
    tensor(0.2500, dtype=torch.float64)
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("n_invalid", default=torch.tensor(0, dtype=torch.int64),
                       dist_reduce_fx="sum")
        self.add_state("n_total", default=torch.tensor(0, dtype=torch.int64),
                       dist_reduce_fx="sum")

    def update(self, valid: Tensor | None = None, *, n_invalid: int | Tensor | None = None,
               n_total: int | Tensor | None = None) -> None:
        """Either ``valid`` (B,) bool, or both counts ``n_invalid`` <= ``n_total``."""
        if valid is not None:
            if n_invalid is not None or n_total is not None:
                raise ValueError("give either a validity tensor or the two counts, not both")
            valid = torch.as_tensor(valid).flatten()
            if valid.dtype != torch.bool:
                raise ValueError(f"valid must be a bool tensor, got {valid.dtype}")
            n_invalid, n_total = (~valid).sum(), valid.numel()
        elif n_invalid is None or n_total is None:
            raise ValueError("give a validity tensor, or both n_invalid and n_total")
        n_invalid = torch.as_tensor(n_invalid, dtype=torch.int64)
        n_total = torch.as_tensor(n_total, dtype=torch.int64)
        if n_invalid.numel() != 1 or n_total.numel() != 1 or not 0 <= n_invalid <= n_total:
            raise ValueError(f"counts must satisfy 0 <= n_invalid <= n_total, got "
                             f"{n_invalid.tolist()} and {n_total.tolist()}")
        self.n_invalid += n_invalid.to(self.n_invalid.device).reshape(())
        self.n_total += n_total.to(self.n_total.device).reshape(())

    def compute(self) -> Tensor:
        return self.n_invalid.to(torch.float64) / self.n_total
