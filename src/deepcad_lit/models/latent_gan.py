"""The latent GAN of DeepCAD (paper section 3.5; supplement "Random generation").

A generator maps Gaussian noise (64) to a latent vector of the autoencoder (256); a critic
scores latent vectors. Both are MLPs with 4 hidden layers of 512 units (the supplement),
trained as a WGAN with gradient penalty (Gulrajani et al. 2017; the loss lives in
``lit/latent_gan.py``).

Decisions the supplement leaves open, and ours:

- Activations: LeakyReLU(0.2) in both networks, the usual choice for WGAN-gp MLPs (the
  l-GAN of Achlioptas et al. that DeepCAD follows uses plain ReLU; either trains).
- No normalisation layers: batch statistics would break the critic's per-sample gradient
  penalty, and the generator is small enough without them.
- The generator's output is linear, not tanh: the autoencoder's z lies in (-1, 1) (tanh), but a
  saturating output slows a Wasserstein critic's signal; the critic learns the box from the
  data. Decoding clips nothing: the decoder accepts any z.
"""

from __future__ import annotations

import torch
from torch import nn


def mlp(d_in: int, d_hidden: int, n_hidden: int, d_out: int, slope: float = 0.2
        ) -> nn.Sequential:
    """``n_hidden`` Linear + LeakyReLU layers of ``d_hidden``, then a linear layer to d_out."""
    layers: list[nn.Module] = []
    d = d_in
    for _ in range(n_hidden):
        layers += [nn.Linear(d, d_hidden), nn.LeakyReLU(slope)]
        d = d_hidden
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


class LatentGenerator(nn.Module):
    """noise (B, d_noise) -> latent (B, d_z)."""

    def __init__(self, d_noise: int = 64, d_z: int = 256, d_hidden: int = 512,
                 n_hidden: int = 4):
        super().__init__()
        self.d_noise, self.d_z = d_noise, d_z
        self.net = mlp(d_noise, d_hidden, n_hidden, d_z)

    def forward(self, noise: torch.Tensor) -> torch.Tensor:
        return self.net(noise)

    def sample_noise(self, n: int, generator: torch.Generator | None = None,
                     device: torch.device | str | None = None) -> torch.Tensor:
        """(n, d_noise) standard normal noise (on ``generator``'s stream when given)."""
        device = device if device is not None else next(self.parameters()).device
        if generator is not None and generator.device != torch.device(device):
            return torch.randn(n, self.d_noise, generator=generator).to(device)
        return torch.randn(n, self.d_noise, generator=generator, device=device)


class LatentCritic(nn.Module):
    """latent (B, d_z) -> score (B,): higher = more like the data (a WGAN critic: no
    sigmoid)."""

    def __init__(self, d_z: int = 256, d_hidden: int = 512, n_hidden: int = 4):
        super().__init__()
        self.net = mlp(d_z, d_hidden, n_hidden, 1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z).squeeze(-1)


def gradient_penalty(critic: nn.Module, real: torch.Tensor, fake: torch.Tensor,
                     generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """WGAN-gp's penalty: E[(||grad_x critic(x)|| - 1)^2] at random points x on the lines
    between real and fake samples (B, d). Returns (penalty, mean gradient norm), both
    differentiable with respect to the critic's parameters."""
    alpha = torch.rand(real.shape[0], 1, generator=generator).to(real)
    x = (alpha * real + (1 - alpha) * fake).requires_grad_(True)
    score = critic(x)
    (grad,) = torch.autograd.grad(score.sum(), x, create_graph=True)
    norm = grad.norm(dim=1)
    return ((norm - 1) ** 2).mean(), norm.mean()


__all__ = ["LatentGenerator", "LatentCritic", "gradient_penalty", "mlp"]
