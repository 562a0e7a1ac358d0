"""The LightningModule of the latent GAN: WGAN with gradient penalty on autoencoder latents.

Manual optimisation (two optimisers, an unequal schedule): every training step is one critic
step on a batch of real latents; every ``n_critic``-th step (5) is followed by one generator
step. An *iteration* is one generator step; the full schedule is 200,000 of them (the
supplement), counted by the module itself (``iterations_done``, saved in the checkpoint), since
Lightning's ``global_step`` counts the steps of both optimisers.

Losses (Gulrajani et al. 2017): critic ``E[D(fake)] - E[D(real)] + lambda * GP`` with lambda =
10; generator ``-E[D(fake)]``. Adam, lr 2e-4, betas (0.5, 0.9) (beta1 0.5 from the supplement,
beta2 0.9 from the WGAN-gp paper), batch 256 (the data module's).

Logged: ``train/loss_critic``, ``train/loss_generator`` (of the latest generator step),
``train/wasserstein`` (E[D(real)] - E[D(fake)], the critic's estimate of the distance),
``train/grad_norm`` (the critic's mean gradient norm at the interpolates), ``train/gp``,
``train/iteration`` -- each of the step the loggers write (every ``trainer.log_every_n_steps``
critic steps and the last one of the fit; :meth:`LatentGANModule.on_train_batch_end`), not of
every step: Lightning writes only those, and each ``self.log`` costs a fixed ~0.4 ms, which
every step made the module 0.86-0.89x the speed of a plain torch loop of the same step at
batch 256 on 2 cores (``benchmarks/latent_gan.py``).

Decoded validity (``validity_weight`` w > 0; 0, the paper's, by default): the generator's loss
gains ``w * E[-log P(valid)]`` of its samples, P(valid) the probability that the frozen
autoencoder's decoding of a sample passes the release's command rules
(:func:`~deepcad_lit.models.validity.syntax_nll`: a segment starts with SOL, a circle is alone
in its loop, a profile has a curve, there is an extrusion), the gradient flowing through the
frozen decoder into the generator. The critic is the paper's; this term is a second,
fixed critic of what the samples decode to. It needs the autoencoder's
network at training time (:meth:`LatentGANModule.attach_autoencoder`, which
``task=train_lgan`` calls); sampling does not. Logged: ``train/syntax_valid``, the mean
P(valid) of the latest generator step's samples.

The checkpoint records the autoencoder it was trained against (``ae_ckpt`` path and
``ae_sha256``), so sampling later needs only this checkpoint (see ``lit/frozen.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L
import torch

from ..models.latent_gan import LatentCritic, LatentGenerator, gradient_penalty
from ..models.validity import syntax_nll
from .checkpoint_kinds import Checkpoint, expect


class LatentGANModule(L.LightningModule):
    """Train the latent GAN; sample latents.

    Args:
        generator, critic: the networks; None rebuilds them from ``generator_config`` /
            ``critic_config`` (what ``load_from_checkpoint`` does).
        ae_ckpt, ae_sha256: the autoencoder whose latents this models.
        lr, beta1, beta2: Adam's, for both networks.
        n_critic: critic steps per generator step.
        gp_weight: lambda of the gradient penalty.
        iterations: generator steps of the full schedule (training stops there).
        validity_weight: w of the decoded-validity term (module doc); 0: none, the paper's.
    """

    def __init__(self, generator: LatentGenerator | None = None,
                 critic: LatentCritic | None = None, ae_ckpt: str = "", ae_sha256: str = "",
                 lr: float = 2e-4, beta1: float = 0.5, beta2: float = 0.9, n_critic: int = 5,
                 gp_weight: float = 10.0, iterations: int = 200_000,
                 validity_weight: float = 0.0,
                 generator_config: Mapping | None = None, critic_config: Mapping | None = None):
        super().__init__()
        self.automatic_optimization = False
        self.save_hyperparameters(ignore=["generator", "critic"])
        if generator is None:
            if generator_config is None:
                raise ValueError("LatentGANModule needs a generator or its generator_config")
            generator = LatentGenerator(**generator_config)
        if critic is None:
            if critic_config is None:
                raise ValueError("LatentGANModule needs a critic or its critic_config")
            critic = LatentCritic(**critic_config)
        if generator.d_z != critic.d_z:
            raise ValueError(f"generator makes {generator.d_z}-d latents, the critic reads "
                             f"{critic.d_z}")
        self.hparams["generator_config"] = dict(generator.config)
        self.hparams["critic_config"] = dict(critic.config)
        self.generator, self.critic = generator, critic
        self.register_buffer("iterations_done", torch.zeros((), dtype=torch.long))
        self.register_buffer("critic_steps", torch.zeros((), dtype=torch.long))
        self._figures: dict[str, torch.Tensor] = {}     # the latest step's, until logged
        self._batch_size = 0
        if validity_weight < 0:
            raise ValueError(f"validity_weight={validity_weight}: expected >= 0 (0: off)")
        # the frozen autoencoder's network for the validity term: kept out of the module's
        # children, so it is neither saved in this checkpoint nor switched to train mode
        self.__dict__["_decoder_net"] = None

    def attach_autoencoder(self, autoencoder) -> None:
        """The frozen autoencoder (a CADAutoencoder, :func:`~.frozen.load_frozen_autoencoder`)
        whose decoder the validity term reads; needed to train with ``validity_weight`` > 0."""
        net = autoencoder.net
        net.eval()
        net.requires_grad_(False)
        self.__dict__["_decoder_net"] = net

    def on_fit_start(self) -> None:
        if self.hparams.validity_weight > 0:
            if self._decoder_net is None:
                raise RuntimeError("validity_weight > 0 needs the autoencoder's decoder: "
                                   "call attach_autoencoder(ae) before the fit "
                                   "(task=train_lgan does)")
            self._decoder_net.to(self.device)

    @classmethod
    def from_release(cls, path) -> "LatentGANModule":
        """The module of a DeepCAD release latent GAN file (``ckpt_epoch200000.pth``, read
        with ``weights_only=True``), in eval mode, fp32: ``forward(noise)`` gives z
        (B, 256), ``critic(z)`` the scores (B,). The file names no autoencoder (``ae_ckpt``
        is empty)."""
        return release_gan_module(expect(path, ("release_gan",), "path"))

    @property
    def d_z(self) -> int:
        return self.generator.d_z

    # --- sampling ----------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None,
               truncation: float | None = None) -> torch.Tensor:
        """(n, d_z) latents from fresh N(0, 1) noise (on ``generator``'s stream when given);
        ``truncation=tau``: the noise truncated to [-tau, tau]
        (:func:`~deepcad_lit.models.latent_gan.truncated_normal`; None, the default, is the
        paper's noise). Training always draws the untruncated noise."""
        return self.generator(self.generator.sample_noise(n, generator, self.device,
                                                          truncation))

    def forward(self, noise: torch.Tensor) -> torch.Tensor:
        return self.generator(noise)

    # --- training ----------------------------------------------------------------------
    def training_step(self, batch: Any, batch_idx: int) -> None:
        real = batch[0] if isinstance(batch, (list, tuple)) else batch
        n = real.shape[0]
        opt_g, opt_c = self.optimizers()
        hp = self.hparams

        with torch.no_grad():
            fake = self.generator(self.generator.sample_noise(n, device=real.device))
        score_real, score_fake = self.critic(real).mean(), self.critic(fake).mean()
        gp, grad_norm = gradient_penalty(self.critic, real, fake)
        loss_critic = score_fake - score_real + hp.gp_weight * gp
        opt_c.zero_grad(set_to_none=True)
        self.manual_backward(loss_critic)
        opt_c.step()
        self.critic_steps += 1

        self._batch_size = n
        self._figures.update({"train/loss_critic": loss_critic.detach(),
                              "train/wasserstein": (score_real - score_fake).detach(),
                              "train/grad_norm": grad_norm.detach(), "train/gp": gp.detach()})

        if int(self.critic_steps) % hp.n_critic == 0:
            self.critic.requires_grad_(False)        # the generator step needs no critic grads
            fake = self.generator(self.generator.sample_noise(n, device=real.device))
            loss_generator = -self.critic(fake).mean()
            loss = loss_generator
            if hp.validity_weight > 0:
                net = self._decoder_net
                nll = syntax_nll(net.command_logits(net.decode_hidden(fake)))
                loss = loss + hp.validity_weight * nll.mean()
                self._figures["train/syntax_valid"] = torch.exp(-nll.detach()).mean()
            opt_g.zero_grad(set_to_none=True)
            self.manual_backward(loss)
            opt_g.step()
            self.critic.requires_grad_(True)
            self.iterations_done += 1
            self._figures["train/loss_generator"] = loss_generator.detach()
        self._figures["train/iteration"] = self.iterations_done.float()
        if int(self.iterations_done) >= hp.iterations:
            self.trainer.should_stop = True

    #: the figures shown on the progress bar
    PROGRESS_BAR = ("train/loss_critic", "train/wasserstein", "train/loss_generator")

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        """Log the step's figures where the loggers write this step (module doc). Runs after
        the callbacks' hook, so a stop set there (the time budget) counts."""
        if self._figures and self._loggers_write_now():
            for name, value in self._figures.items():
                self.log(name, value, on_step=True, on_epoch=False, batch_size=self._batch_size,
                         prog_bar=name in self.PROGRESS_BAR)
            self._figures = {}

    def _loggers_write_now(self) -> bool:
        """Whether Lightning writes this training step's values to the loggers: every
        ``log_every_n_steps`` batches (one critic step each), under ``fast_dev_run``, and at
        the last step of the fit (a stop, ``max_steps`` reached, the last batch of the last
        epoch), whose values are also the ``callback_metrics`` a task reports."""
        t = self.trainer
        every = int(t.log_every_n_steps or 0)
        if t.fast_dev_run or t.should_stop or (every > 0 and int(self.critic_steps) % every == 0):
            return True
        if t.max_steps is not None and 0 <= t.max_steps <= t.global_step:
            return True
        return bool(t.is_last_batch and t.max_epochs is not None and 0 <= t.max_epochs
                    <= t.current_epoch + 1)

    def configure_optimizers(self):
        hp = self.hparams
        betas = (hp.beta1, hp.beta2)
        return [torch.optim.Adam(self.generator.parameters(), lr=hp.lr, betas=betas),
                torch.optim.Adam(self.critic.parameters(), lr=hp.lr, betas=betas)]


def release_gan_module(ckpt: Checkpoint, ae_ckpt: str = "", ae_sha256: str = ""):
    """The LatentGANModule of a release GAN file (three hidden layers, LeakyReLU 0.01, a
    tanh output: format.md section 8), in eval mode, fp32."""
    from ..models.latent_gan import mlp_config, state_dict_from_release

    g_state, d_state = ckpt.state["netG_state_dict"], ckpt.state["netD_state_dict"]
    g, d = mlp_config(g_state), mlp_config(d_state)
    generator = LatentGenerator(d_noise=g["d_in"], d_z=g["d_out"], d_hidden=g["d_hidden"],
                                n_hidden=g["n_hidden"], slope=0.01, tanh=True)
    critic = LatentCritic(d_z=d["d_in"], d_hidden=d["d_hidden"], n_hidden=d["n_hidden"],
                          slope=0.01)
    generator.load_state_dict(state_dict_from_release(g_state))
    critic.load_state_dict(state_dict_from_release(d_state))
    module = LatentGANModule(generator, critic, ae_ckpt=ae_ckpt, ae_sha256=ae_sha256)
    return module.float().eval()


__all__ = ["LatentGANModule", "release_gan_module"]
