"""The distributed strategy of ``trainer=ddp`` and ``trainer=ddp_sim``: Lightning's DDP whose
mean of a count across processes is exact.

A value logged with ``sync_dist=True`` and reduced by its mean over an epoch (``val/loss``,
``test/loss``) is, per process, a sum weighted by batch size and the count of samples; at the
epoch's end Lightning averages both over the processes and divides. The count is an integer
tensor, and Lightning's average of an integer tensor divides in integers: with 35 test
models on one process and 34 on the other it counts 34 + 34, and ``test/loss`` came out
69/68 of a single process's. Lightning's padded sampler hid that (every process the same
count, some models twice); the unpadded shares of the validation and test splits
(:func:`deepcad_lit.data.datamodule.unpadded_shard`) need the exact mean.
"""

from __future__ import annotations

from typing import Any

import torch
from lightning.pytorch.strategies import DDPStrategy as LightningDDPStrategy
from torch import Tensor


def _is_mean(reduce_op: Any) -> bool:
    if reduce_op is None:
        return True                                   # Lightning's default: the mean
    if isinstance(reduce_op, str):
        return reduce_op.lower() in ("mean", "avg")
    return reduce_op == torch.distributed.ReduceOp.AVG


class DDPStrategy(LightningDDPStrategy):
    """``lightning.pytorch.strategies.DDPStrategy`` (same arguments; ``start_method="spawn"``
    is ``ddp_spawn``) whose mean of an integer tensor over the processes is a float, not
    rounded down (module doc)."""

    def reduce(self, tensor: Tensor, group: Any | None = None,
               reduce_op: Any = "mean") -> Tensor:
        if isinstance(tensor, Tensor) and not torch.is_floating_point(tensor) \
                and _is_mean(reduce_op):
            tensor = tensor.to(torch.float64)
        return super().reduce(tensor, group, reduce_op=reduce_op)


__all__ = ["DDPStrategy"]
