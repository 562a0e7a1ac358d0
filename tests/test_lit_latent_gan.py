"""The latent GAN: the gradient penalty against its closed form, learning a toy latent
distribution, the checkpoint round trip (weights_only loading, the autoencoder's reference),
the time budget's schedule, and the latents cache."""

from __future__ import annotations

import math

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from deepcad_lit.data.latents import Latents, read_latents, write_latents
from deepcad_lit.lit.callbacks import TimeBudget, budget_lr_factor
from deepcad_lit.lit.latent_gan import LatentGANModule
from deepcad_lit.models.latent_gan import LatentCritic, LatentGenerator, gradient_penalty


def small_gan(d_z: int = 2, **kw) -> LatentGANModule:
    return LatentGANModule(LatentGenerator(d_noise=4, d_z=d_z, d_hidden=32, n_hidden=2),
                           LatentCritic(d_z=d_z, d_hidden=32, n_hidden=2),
                           ae_ckpt="/x/ae.ckpt", ae_sha256="ab" * 32, **kw)


def test_gradient_penalty_of_a_linear_critic_is_its_closed_form():
    critic = torch.nn.Linear(3, 1)
    with torch.no_grad():
        critic.weight.copy_(torch.tensor([[0.6, 0.0, 0.8]]) * 2.5)   # norm 2.5
    real, fake = torch.randn(16, 3), torch.randn(16, 3)
    gp, norm = gradient_penalty(lambda x: critic(x).squeeze(-1), real, fake)
    assert float(norm) == pytest.approx(2.5, rel=1e-6)
    assert float(gp) == pytest.approx((2.5 - 1) ** 2, rel=1e-6)
    gp.backward()
    assert critic.weight.grad is not None and critic.weight.grad.abs().sum() > 0


def test_the_gan_moves_towards_the_data():
    torch.manual_seed(0)
    data = torch.randn(512, 2) * 0.05 + torch.tensor([0.6, -0.4])
    model = small_gan(lr=2e-3, iterations=150)
    before = model.sample(512, torch.Generator().manual_seed(1)).mean(0)
    trainer = L.Trainer(max_epochs=1000, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(model, DataLoader(TensorDataset(data), batch_size=64, shuffle=True,
                                  drop_last=True))
    assert int(model.iterations_done) == 150 and int(model.critic_steps) == 750
    after = model.sample(512, torch.Generator().manual_seed(1)).mean(0)
    target = data.mean(0)
    assert (after - target).norm() < 0.5 * (before - target).norm()
    assert math.isfinite(float(trainer.callback_metrics["train/wasserstein"]))


def test_checkpoint_round_trip(tmp_path):
    model = small_gan()
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(model)
    path = tmp_path / "lgan.ckpt"
    trainer.save_checkpoint(path)
    back = LatentGANModule.load_from_checkpoint(str(path))         # weights_only by default
    assert back.hparams.ae_ckpt == "/x/ae.ckpt" and back.hparams.ae_sha256 == "ab" * 32
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    torch.testing.assert_close(back.eval().sample(5, g1), model.eval().sample(5, g2))
    state = torch.load(path, weights_only=True)
    assert state["hyper_parameters"]["generator_config"]["d_z"] == 2


def test_budget_schedule():
    assert budget_lr_factor(0.0, 0.1) == pytest.approx(0.01)
    assert budget_lr_factor(0.1, 0.1, 0.0) == pytest.approx(1.0)
    assert budget_lr_factor(1.0, 0.1, 0.05) == pytest.approx(0.05)
    values = [budget_lr_factor(f / 100, 0.05) for f in range(5, 101)]
    assert all(a >= b for a, b in zip(values, values[1:]))          # decays monotonically
    cb = TimeBudget(minutes=None)
    assert not cb.active
    cb = TimeBudget(minutes=2.0)
    cb.load_state_dict({"elapsed": 30.0})
    assert cb.fraction() == pytest.approx(0.25)


def test_time_budget_stops_and_shapes_the_learning_rate():
    model = small_gan(iterations=10**9)
    seen = []

    class Spy(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            seen.append(trainer.optimizers[0].param_groups[0]["lr"])

    budget = TimeBudget(minutes=0.02, warmup=0.5, final=0.0)
    trainer = L.Trainer(max_epochs=10**6, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, callbacks=[budget, Spy()])
    data = torch.randn(64, 2)
    trainer.fit(model, DataLoader(TensorDataset(data), batch_size=16, drop_last=True))
    assert 1.1 < budget.elapsed() < 10                       # stopped soon after 1.2 s
    assert max(seen) <= 2e-4 * 1.0001 and seen[0] < 1e-4     # warm-up from near zero


def test_latents_file_round_trip_and_bad_files(tmp_path):
    z = np.random.default_rng(0).normal(size=(5, 8)).astype(np.float32)
    path = write_latents(tmp_path / "a.h5", Latents([f"0001/{i}" for i in range(5)], z,
                                                    "f" * 64, "train", "ours"))
    back = read_latents(path)
    assert back.ids[2] == "0001/2" and back.ae_sha256 == "f" * 64
    np.testing.assert_array_equal(back.z, z)
    (tmp_path / "bad.h5").write_bytes(b"not an h5 file")
    from deepcad_lit.cad import CADFormatError
    with pytest.raises(CADFormatError, match="bad.h5"):
        read_latents(tmp_path / "bad.h5")
    with pytest.raises(FileNotFoundError, match="task=encode"):
        read_latents(tmp_path / "missing.h5")


def test_warm_up_in_steps_holds_on_a_slow_machine():
    """warmup_steps: however few steps the budget's share holds (a slow or busy machine;
    here the share is ~0), the rate rises linearly over that many of Lightning's steps:
    base x min(1, (global_step + 1) / warmup_steps)."""
    model = small_gan(iterations=10**9)
    seen = []

    class Spy(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            seen.append((trainer.global_step, trainer.optimizers[1].param_groups[0]["lr"]))

    budget = TimeBudget(minutes=60, warmup=1e-9, final=1.0, warmup_steps=40)
    trainer = L.Trainer(max_steps=30, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, callbacks=[budget, Spy()])
    data = torch.randn(64, 2)
    trainer.fit(model, DataLoader(TensorDataset(data), batch_size=16, drop_last=True))
    for step, lr in seen:
        assert lr == pytest.approx(2e-4 * min(1.0, (step + 1) / 40)), (step, lr)
    assert seen[-1][1] < 2e-4 and len({lr for _, lr in seen}) > 5


def _fit_counting_logs(model, tmp_path, **trainer_kw):
    """Fit ``model`` on 64 toy latents (4 batches an epoch) with a CSV logger; the names it
    passed to ``self.log`` and the CSV rows."""
    import csv

    from lightning.pytorch.loggers import CSVLogger

    logged: list[str] = []
    log = model.log

    def counting(name, *args, **kwargs):
        logged.append(name)
        return log(name, *args, **kwargs)

    model.log = counting
    trainer = L.Trainer(logger=CSVLogger(tmp_path, name="csv", version=""),
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, **trainer_kw)
    trainer.fit(model, DataLoader(TensorDataset(torch.randn(64, 2)), batch_size=16,
                                  drop_last=True))
    path = tmp_path / "csv" / "metrics.csv"
    rows = list(csv.DictReader(path.open(newline=""))) if path.is_file() else []
    return trainer, logged, rows


def test_the_figures_are_logged_where_the_loggers_write_them_and_at_the_end(tmp_path):
    """15 iterations (75 critic steps) with log_every_n_steps=10: self.log runs at the steps
    Lightning writes (10, 20, ..., 70) and at the last one (75), not at every step; every
    written row holds the figures of its own step (train/iteration = critic steps // 5 there),
    none a stale one; the end's figures are the callback metrics."""
    model = small_gan(iterations=15)
    trainer, logged, rows = _fit_counting_logs(model, tmp_path, max_epochs=10**6,
                                               log_every_n_steps=10)
    assert int(model.critic_steps) == 75
    figures = {"train/loss_critic", "train/wasserstein", "train/grad_norm", "train/gp",
               "train/iteration", "train/loss_generator"}
    assert set(logged) == figures and len(logged) == 8 * len(figures)     # 7 + the last
    steps = [int(r["step"]) + 1 for r in rows]                            # critic steps done
    assert steps == [10, 20, 30, 40, 50, 60, 70, 75]
    assert [float(r["train/iteration"]) for r in rows] == [s // 5 for s in steps]
    assert all(r["train/wasserstein"] not in ("", None) for r in rows)
    assert float(trainer.callback_metrics["train/iteration"]) == 15


def test_a_fit_ended_by_max_steps_logs_its_last_step(tmp_path):
    """max_steps counts both optimisers' steps: 24 = 20 critic + 4 generator steps. With a
    logging interval longer than the fit, its last step is still logged, for the callback
    metrics a task reports (Lightning writes no row for it: it is no step of the interval and
    no stop)."""
    model = small_gan(iterations=10**9)
    trainer, logged, rows = _fit_counting_logs(model, tmp_path, max_steps=24,
                                               log_every_n_steps=50)
    assert int(model.critic_steps) == 20 and int(model.iterations_done) == 4
    assert len(logged) == 6 and float(trainer.callback_metrics["train/iteration"]) == 4
    assert math.isfinite(float(trainer.callback_metrics["train/loss_generator"]))
    assert rows == []
