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


# --- the truncation of the noise --------------------------------------

def test_truncated_noise_stays_within_tau_and_is_the_truncated_normal():
    """Every coordinate within [-tau, tau]; the ones the plain draw had inside keep their
    values (a redraw, not a clamp); the distribution is the normal truncated there: its
    standard deviation is the closed form, no mass piled at the bound."""
    from deepcad_lit.models.latent_gan import truncated_normal

    plain = torch.randn(1000, 64, generator=torch.Generator().manual_seed(5))
    for tau in (3.0, 1.0, 0.5, 0.1):
        x = truncated_normal((1000, 64), tau, torch.Generator().manual_seed(5))
        assert x.shape == (1000, 64) and float(x.abs().max()) <= tau
        inside = plain.abs() <= tau
        assert torch.equal(x[inside], plain[inside])
        # Var of N(0, 1) truncated to [-t, t]: 1 - 2 t phi(t) / (2 Phi(t) - 1)
        phi = math.exp(-tau * tau / 2) / math.sqrt(2 * math.pi)
        mass = math.erf(tau / math.sqrt(2))
        assert float(x.std()) == pytest.approx(math.sqrt(1 - 2 * tau * phi / mass), rel=0.01)
        assert float((x.abs() > 0.99 * tau).float().mean()) < 0.02     # no pile at the bound


def test_truncated_noise_is_reproducible_by_seed_and_none_is_the_plain_draw():
    from deepcad_lit.models.latent_gan import truncated_normal

    def draw(tau, seed):
        return truncated_normal((256, 64), tau, torch.Generator().manual_seed(seed))
    assert torch.equal(draw(0.5, 1), draw(0.5, 1))
    assert not torch.equal(draw(0.5, 1), draw(0.5, 2))
    assert torch.equal(draw(None, 1), torch.randn(256, 64, generator=torch.Generator()
                                                  .manual_seed(1)))       # bitwise


def test_the_gans_samples_with_truncation_none_are_the_samples_of_before():
    """sample(truncation=None) and task=generate's decode_batch give bitwise the draws they
    gave before the option (the generator on N(0, 1) noise of the same seeded stream); a
    truncation changes them and keeps the noise within its bound."""
    from deepcad_lit.runs.generation import decode_batch

    gan = small_gan(d_z=3).eval()
    g = lambda: torch.Generator().manual_seed(11)     # noqa: E731
    before = gan.generator(torch.randn(7, 4, generator=g()))
    assert torch.equal(gan.sample(7, g()), before)
    assert torch.equal(gan.sample(7, g(), truncation=None), before)
    assert not torch.equal(gan.sample(7, g(), truncation=0.5), before)
    assert float(gan.generator.sample_noise(500, g(), truncation=0.5).abs().max()) <= 0.5

    class Identity:                       # "decodes" z into itself
        def decode_vectors(self, z):
            return z
    state = int(np.random.SeedSequence([3, 2]).generate_state(1)[0])
    old = gan.generator(torch.randn(5, 4, generator=torch.Generator().manual_seed(state)))
    old = old.detach()
    np.testing.assert_array_equal(decode_batch(gan, Identity(), 2, 5, 3), old.numpy())
    np.testing.assert_array_equal(decode_batch(gan, Identity(), 2, 5, 3, None), old.numpy())
    np.testing.assert_array_equal(decode_batch(gan, Identity(), 2, 5, 3, 0.5),
                                  decode_batch(gan, Identity(), 2, 5, 3, 0.5))


@pytest.mark.parametrize("tau", [0, 0.0, -1.0, float("nan"), True, "half"])
def test_a_bad_truncation_is_refused_naming_the_key(tau):
    from deepcad_lit.cad.errors import UsageError
    from deepcad_lit.models.latent_gan import truncated_normal
    from deepcad_lit.tasks.generate import check_truncation

    with pytest.raises(ValueError, match="a number > 0"):
        truncated_normal((2, 2), tau)
    with pytest.raises(UsageError, match=r"^truncation=.* is not a truncation of the GAN's "
                                         r"noise: it must be a number > 0") as e:
        check_truncation(tau)
    assert "truncation=null" in e.value.fix
    with pytest.raises(UsageError, match="^gan_truncation="):
        check_truncation(tau, key="gan_truncation")
    assert check_truncation(None) is None and check_truncation(1) == 1.0


def _decoded_valid(model: LatentGANModule, net, n: int = 256) -> float:
    """The mean P(valid) (models/validity.py) of n samples' decoding by ``net``."""
    from deepcad_lit.models.validity import syntax_nll
    with torch.no_grad():
        z = model.sample(n, torch.Generator().manual_seed(7))
        return float(torch.exp(-syntax_nll(net.command_logits(net.decode_hidden(z)))).mean())


def _fit_on_latents(model: LatentGANModule, latents: torch.Tensor) -> None:
    trainer = L.Trainer(max_epochs=1000, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(model, DataLoader(TensorDataset(latents), batch_size=64, shuffle=True,
                                  drop_last=True))


def test_the_validity_term_raises_the_decoded_validity_and_stays_out_of_the_checkpoint(
        tmp_path):
    """validity_weight > 0: the generator's samples decode (by a frozen autoencoder) into
    sequences that pass the command rules more often than the same GAN's without it, from
    the same seed; the decoder is not saved in the GAN's checkpoint, which loads without it;
    the fit without an attached autoencoder is refused."""
    from conftest import tiny_autoencoder_ckpt
    from deepcad_lit.lit.frozen import load_frozen_autoencoder

    ae = load_frozen_autoencoder(tiny_autoencoder_ckpt(tmp_path / "ae.ckpt"))
    net = ae.net
    latents = torch.randn(512, 16) * 0.3
    results = {}
    for weight in (0.0, 20.0):
        torch.manual_seed(0)
        model = small_gan(d_z=16, lr=2e-3, iterations=100, n_critic=1,
                          validity_weight=weight)
        if weight:
            model.attach_autoencoder(ae)
        before = _decoded_valid(model, net)
        _fit_on_latents(model, latents)
        results[weight] = (before, _decoded_valid(model, net))
    # an untrained decoder: few samples pass at first (~1.5%); 0.061 against 0.013 measured
    assert results[0.0][0] == pytest.approx(results[20.0][0])        # the same start
    assert results[20.0][1] > 2 * results[20.0][0]
    assert results[20.0][1] > 2 * results[0.0][1]
    assert not any(p.requires_grad for p in net.parameters())          # still frozen

    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(model)
    trainer.save_checkpoint(tmp_path / "lgan.ckpt")
    state = torch.load(tmp_path / "lgan.ckpt", weights_only=True)
    assert {k.split(".")[0] for k in state["state_dict"]} == {
        "generator", "critic", "iterations_done", "critic_steps"}
    back = LatentGANModule.load_from_checkpoint(str(tmp_path / "lgan.ckpt"))
    assert back.hparams.validity_weight == 20.0 and back.sample(3).shape == (3, 16)

    with pytest.raises(RuntimeError, match="attach_autoencoder"):
        _fit_on_latents(small_gan(d_z=16, iterations=2, validity_weight=1.0), latents)
    with pytest.raises(ValueError, match="validity_weight"):
        small_gan(validity_weight=-1.0)
