"""Callbacks shared by the LightningModules.

:class:`TimeBudget` bounds a fit by wall-clock time and, where the module has no scheduler of
its own, sizes the learning-rate schedule to that time: a linear warm-up over the first
``warmup`` share of the budget, then a cosine decay to ``final`` x the base rate at its end.
A step-based schedule (the paper's 2000-step warm-up, its 1000 epochs) cannot fit a budget
whose step count depends on the machine; a schedule in time fits any machine. The elapsed time
is saved in the checkpoint, so a resumed run continues its budget and its schedule. Its clock
also runs without a budget, and each validation of a fit logs it (``time/minutes``). In a
distributed fit every process follows the clock of global rank 0.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import lightning as L
from lightning.pytorch.trainer.states import TrainerFn

log = logging.getLogger(__name__)

#: The logged value of :class:`TimeBudget` at each validation of a fit: wall-clock minutes
#: since training started (after the sanity check), validation included; a resumed run goes
#: on from its checkpoint's minutes.
TIME_KEY = "time/minutes"


def budget_lr_factor(fraction: float, warmup: float = 0.05, final: float = 0.05) -> float:
    """The learning-rate factor at ``fraction`` (elapsed / budget, in [0, 1]).

    >>> [round(budget_lr_factor(f, 0.1, 0.0), 3) for f in (0.0, 0.05, 0.1, 0.55, 1.0)]
    [0.01, 0.5, 1.0, 0.5, 0.0]
    """
    fraction = min(max(fraction, 0.0), 1.0)
    if warmup > 0 and fraction < warmup:
        return max(fraction / warmup, 0.01)
    progress = (fraction - warmup) / max(1.0 - warmup, 1e-9)
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * progress))


class TimeBudget(L.Callback):
    """Stop a fit after ``minutes`` of wall-clock time (None: no bound, only the clock runs),
    log the minutes so far at each validation (:data:`TIME_KEY`), and shape the learning
    rate to the budget (``shape_lr``; only where the module configured no scheduler of its
    own, else its schedule is kept and only the bound holds).

    Args:
        minutes: the budget of the fit (validation included).
        warmup: the share of the budget spent warming up linearly.
        final: the learning rate at the end, a share of the base rate.
        shape_lr: size the schedule to the budget.
        warmup_steps: also warm up linearly over this many optimizer steps (0: none): the
            factor is the smaller of the two, so a slow or busy machine, whose share of the
            budget holds few steps, still warms up over as many steps as a fast one.
    """

    def __init__(self, minutes: float | None = None, warmup: float = 0.05, final: float = 0.05,
                 shape_lr: bool = True, warmup_steps: int = 0):
        super().__init__()
        self.seconds = None if minutes is None else float(minutes) * 60.0
        self.warmup, self.final, self.shape_lr = float(warmup), float(final), bool(shape_lr)
        self.warmup_steps = int(warmup_steps or 0)
        self.elapsed_before = 0.0          # seconds spent by earlier runs (from a checkpoint)
        self._start: float | None = None
        self._base_lrs: list[list[float]] | None = None
        self._shaping = False

    @property
    def active(self) -> bool:
        return self.seconds is not None and self.seconds > 0

    def elapsed(self) -> float:
        now = time.monotonic()
        return self.elapsed_before + (now - self._start if self._start is not None else 0.0)

    def fraction(self) -> float:
        return self.elapsed() / self.seconds if self.active else 0.0

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = time.monotonic()     # the clock runs with no budget too (time/minutes)
        if not self.active:
            return
        self._shaping = self.shape_lr and not trainer.lr_scheduler_configs
        if self._shaping:
            self._base_lrs = [[g.get("initial_lr", g["lr"]) for g in opt.param_groups]
                              for opt in trainer.optimizers]
            for opt, base in zip(trainer.optimizers, self._base_lrs):
                for g, lr in zip(opt.param_groups, base):
                    g["initial_lr"] = lr
        log.info("time budget: %.1f min (%.1f used before); learning rate %s",
                 self.seconds / 60, self.elapsed_before / 60,
                 f"warm-up over {self.warmup:.0%} of it"
                 + (f" and at least {self.warmup_steps} steps" if self.warmup_steps else "")
                 + f", cosine decay to {self.final:g}x"
                 if self._shaping else "as the model schedules it")

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule,
                             batch: Any, batch_idx: int) -> None:
        if not (self.active and self._shaping):
            return
        factor = budget_lr_factor(self._agreed(trainer, self.fraction()), self.warmup,
                                  self.final)
        if self.warmup_steps:
            factor = min(factor, max(trainer.global_step + 1, 1) / self.warmup_steps)
        for opt, base in zip(trainer.optimizers, self._base_lrs):
            for g, lr in zip(opt.param_groups, base):
                g["lr"] = lr * factor

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule,
                           outputs: Any, batch: Any, batch_idx: int) -> None:
        if not self.active:
            return
        if self._agreed(trainer, self.elapsed() >= self.seconds) and not trainer.should_stop:
            log.info("time budget of %.1f min reached at step %d; stopping",
                     self.seconds / 60, trainer.global_step)
            trainer.should_stop = True

    @staticmethod
    def _agreed(trainer: L.Trainer, value: Any) -> Any:
        """``value`` as the process of global rank 0 has it. Each process of a distributed
        fit reads its own clock: the processes must apply one learning rate (or their weights
        part) and stop at one step (or those that go on wait for the others forever)."""
        return trainer.strategy.broadcast(value) if trainer.world_size > 1 else value

    def on_validation_epoch_end(self, trainer: L.Trainer,
                                pl_module: L.LightningModule) -> None:
        """Log :data:`TIME_KEY`, the fit's wall-clock minutes so far by this clock, beside
        each validation's figures (the same row of the CSV log), so a validation curve says
        when a quality was reached, measured rather than estimated from steps. Not in the
        sanity check, nor in ``trainer.validate`` outside a fit."""
        if (self._start is None or trainer.sanity_checking
                or trainer.state.fn != TrainerFn.FITTING):
            return
        pl_module.log(TIME_KEY, self.elapsed() / 60.0, on_step=False, on_epoch=True,
                      sync_dist=True)       # every process's clock: one value (their mean)

    def state_dict(self) -> dict[str, Any]:
        return {"elapsed": self.elapsed(), "seconds": self.seconds}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.elapsed_before = float(state_dict.get("elapsed", 0.0))


__all__ = ["TimeBudget", "budget_lr_factor", "TIME_KEY"]
