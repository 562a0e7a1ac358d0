"""The LightningModule of the latent GAN: WGAN with gradient penalty on autoencoder latents.

Manual optimisation (two optimisers, an unequal schedule): every training step is one critic
step on a batch of real latents; every ``n_critic``-th step (5) is followed by one generator
step. An *iteration* is one generator step; the full schedule is 200,000 of them (the
supplement), counted by the module itself (``iterations_done``, saved in the checkpoint), since
Lightning's ``global_step`` counts the steps of both optimisers.

Losses (Gulrajani et al. 2017): critic ``E[D(fake)] - E[D(real)] + lambda * GP`` with lambda =
10; generator ``-E[D(fake)]``. Adam, lr 2e-4, betas (0.5, 0.9) (beta1 0.5 from the supplement,
beta2 0.9 from the WGAN-gp paper), batch 256 (the data module's).

Logged every step: ``train/loss_critic``, ``train/loss_generator`` (on generator steps),
``train/wasserstein`` (E[D(real)] - E[D(fake)], the critic's estimate of the distance),
``train/grad_norm`` (the critic's mean gradient norm at the interpolates), ``train/gp``,
``train/iteration``.

The checkpoint records the autoencoder it was trained against (``ae_ckpt`` path and
``ae_sha256``), so sampling later needs only this checkpoint (see ``lit/frozen.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L
import torch

from ..models.latent_gan import LatentCritic, LatentGenerator, gradient_penalty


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
    """

    def __init__(self, generator: LatentGenerator | None = None,
                 critic: LatentCritic | None = None, ae_ckpt: str = "", ae_sha256: str = "",
                 lr: float = 2e-4, beta1: float = 0.5, beta2: float = 0.9, n_critic: int = 5,
                 gp_weight: float = 10.0, iterations: int = 200_000,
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

    @classmethod
    def from_release(cls, path) -> "LatentGANModule":
        """The module of a DeepCAD release latent GAN file (``ckpt_epoch200000.pth``, read
        with ``weights_only=True``), in eval mode, fp32: ``forward(noise)`` gives z
        (B, 256), ``critic(z)`` the scores (B,). The file names no autoencoder (``ae_ckpt``
        is empty)."""
        from .checkpoints import expect, release_gan_module
        return release_gan_module(expect(path, ("release_gan",), "path"))

    @property
    def d_z(self) -> int:
        return self.generator.d_z

    # --- sampling ----------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, d_z) latents from fresh noise (on ``generator``'s stream when given)."""
        return self.generator(self.generator.sample_noise(n, generator, self.device))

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

        log = dict(on_step=True, on_epoch=False, batch_size=n)
        self.log("train/loss_critic", loss_critic.detach(), prog_bar=True, **log)
        self.log("train/wasserstein", (score_real - score_fake).detach(), prog_bar=True, **log)
        self.log("train/grad_norm", grad_norm.detach(), **log)
        self.log("train/gp", gp.detach(), **log)

        if int(self.critic_steps) % hp.n_critic == 0:
            self.critic.requires_grad_(False)        # the generator step needs no critic grads
            fake = self.generator(self.generator.sample_noise(n, device=real.device))
            loss_generator = -self.critic(fake).mean()
            opt_g.zero_grad(set_to_none=True)
            self.manual_backward(loss_generator)
            opt_g.step()
            self.critic.requires_grad_(True)
            self.iterations_done += 1
            self.log("train/loss_generator", loss_generator.detach(), prog_bar=True, **log)
        self.log("train/iteration", self.iterations_done.float(), **log)
        if int(self.iterations_done) >= hp.iterations:
            self.trainer.should_stop = True

    def configure_optimizers(self):
        hp = self.hparams
        betas = (hp.beta1, hp.beta2)
        return [torch.optim.Adam(self.generator.parameters(), lr=hp.lr, betas=betas),
                torch.optim.Adam(self.critic.parameters(), lr=hp.lr, betas=betas)]


__all__ = ["LatentGANModule"]
