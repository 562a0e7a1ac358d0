"""lit/callbacks.py: TimeBudget's clock logged at each validation (``time/minutes``), the
figure the time to quality is read from. The budget's schedule and stop
are tested with the latent GAN (tests/test_lit_latent_gan.py)."""

from __future__ import annotations

import csv
import time

import lightning as L
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger
from torch.utils.data import DataLoader, TensorDataset

from deepcad_lit.lit.callbacks import TIME_KEY, TimeBudget

STEP_SECONDS = 0.05


class Slow(L.LightningModule):
    """A linear model whose training steps each take ``STEP_SECONDS``, validated each epoch."""

    def __init__(self):
        super().__init__()
        self.layer = torch.nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        time.sleep(STEP_SECONDS)
        (x,) = batch
        return self.layer(x).pow(2).mean()

    def validation_step(self, batch, batch_idx):
        (x,) = batch
        self.log("val/loss", self.layer(x).pow(2).mean())

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def loader() -> DataLoader:
    return DataLoader(TensorDataset(torch.randn(32, 2)), batch_size=8)      # 4 steps an epoch


def rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("minutes", [None, 60.0])
def test_each_validation_logs_the_minutes_since_training_started(tmp_path, minutes):
    """With or without a budget: every validation's row of the CSV log has time/minutes,
    rising, at least the steps' sleep before it and at most the fit's wall-clock time;
    the training rows have none, and the sanity check logs none."""
    clock = TimeBudget(minutes=minutes)
    trainer = L.Trainer(max_epochs=3, logger=CSVLogger(tmp_path, name="csv", version=""),
                        callbacks=[clock], enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        log_every_n_steps=1, num_sanity_val_steps=1)
    t0 = time.monotonic()
    trainer.fit(Slow(), loader(), loader())
    wall = (time.monotonic() - t0) / 60
    logged = rows(tmp_path / "csv" / "metrics.csv")
    validations = [r for r in logged if r.get("val/loss")]
    assert [int(r["step"]) for r in validations] == [3, 7, 11]    # one per epoch, no sanity
    minutes_at = [float(r[TIME_KEY]) for r in validations]
    assert all(a < b for a, b in zip(minutes_at, minutes_at[1:]))
    for epoch, m in enumerate(minutes_at):
        assert 4 * (epoch + 1) * STEP_SECONDS / 60 <= m <= wall
    assert not any(r.get(TIME_KEY) for r in logged if not r.get("val/loss"))
    assert float(trainer.callback_metrics[TIME_KEY]) == pytest.approx(minutes_at[-1])


def test_a_resumed_clock_goes_on_and_validate_alone_logs_no_time(tmp_path):
    """A checkpoint's elapsed seconds carry over (a resumed run's minutes go on from them);
    trainer.validate outside a fit logs no time."""
    clock = TimeBudget()
    clock.load_state_dict({"elapsed": 120.0})
    trainer = L.Trainer(max_epochs=1, logger=False, callbacks=[clock],
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0)
    model = Slow()
    trainer.fit(model, loader(), loader())
    assert 2.0 < float(trainer.callback_metrics[TIME_KEY]) < 2.5
    (result,) = trainer.validate(model, loader(), verbose=False)
    assert TIME_KEY not in result and "val/loss" in result
