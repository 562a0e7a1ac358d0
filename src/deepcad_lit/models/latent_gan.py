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

- The noise: N(0, 1) of ``d_noise`` (64) in training and, by default, in sampling, as the paper
  ("a random vector from a multivariate Gaussian") and the release do. Sampling may instead
  truncate it (``truncation=tau``: :func:`truncated_normal`, each coordinate resampled while
  |n| > tau), an option for samples nearer the modes of the generator; it is not the paper's
  protocol, and every report of a truncated sample says so.

The release's GAN (format.md section 8; ``conf/model/latent_gan_release.yaml``) is the same
classes with ``n_hidden=3``, ``slope=0.01`` and ``tanh=True``; its state-dict keys are ours
with ``main.`` for ``net.`` (:func:`state_dict_from_release`, :func:`state_dict_to_release`).
"""

from __future__ import annotations

import math

import torch
from torch import nn


def check_tau(tau: float | None) -> float | None:
    """``tau`` as a float (None: no truncation); a ValueError unless it is a number > 0."""
    if tau is None:
        return None
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or math.isnan(tau) \
            or tau <= 0:
        raise ValueError(f"truncation {tau!r} is not a bound of the noise: a number > 0 "
                         "(each coordinate resampled while |n| > it), or None for none")
    return float(tau)


def truncated_normal(shape: tuple[int, ...], tau: float | None,
                     generator: torch.Generator | None = None,
                     device: torch.device | str | None = None) -> torch.Tensor:
    """Standard normal noise of ``shape``, each coordinate with |n| > ``tau`` drawn again (from
    the same stream) until |n| <= tau: the normal truncated to [-tau, tau] (the "truncation
    trick" of BigGAN, Brock et al. 2019). ``tau=None``: ``torch.randn`` itself, the same draws
    bitwise. The first draw is the untruncated noise, so coordinates already inside the bound
    keep their values; each round redraws those still outside, of which a share P(|n| > tau)
    stays outside (tau 1: 32%, tau 0.5: 62%), so a batch takes a few dozen small rounds."""
    tau = check_tau(tau)
    x = torch.randn(shape, generator=generator, device=device)
    if tau is None:
        return x
    flat = x.view(-1)
    idx = torch.nonzero(flat.abs() > tau).squeeze(1)
    while idx.numel():
        fresh = torch.randn(idx.numel(), generator=generator, device=device)
        flat[idx] = fresh
        idx = idx[fresh.abs() > tau]
    return x


def mlp(d_in: int, d_hidden: int, n_hidden: int, d_out: int, slope: float = 0.2,
        tanh: bool = False) -> nn.Sequential:
    """``n_hidden`` Linear + LeakyReLU layers of ``d_hidden``, then a linear layer to d_out
    (and a tanh)."""
    layers: list[nn.Module] = []
    d = d_in
    for _ in range(n_hidden):
        layers += [nn.Linear(d, d_hidden), nn.LeakyReLU(slope)]
        d = d_hidden
    layers.append(nn.Linear(d, d_out))
    if tanh:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class LatentGenerator(nn.Module):
    """noise (B, d_noise) -> latent (B, d_z). ``config``: the constructor's arguments."""

    def __init__(self, d_noise: int = 64, d_z: int = 256, d_hidden: int = 512,
                 n_hidden: int = 4, slope: float = 0.2, tanh: bool = False):
        super().__init__()
        self.d_noise, self.d_z = d_noise, d_z
        self.config = dict(d_noise=d_noise, d_z=d_z, d_hidden=d_hidden, n_hidden=n_hidden,
                           slope=float(slope), tanh=bool(tanh))
        self.net = mlp(d_noise, d_hidden, n_hidden, d_z, slope, tanh)

    def forward(self, noise: torch.Tensor) -> torch.Tensor:
        return self.net(noise)

    def sample_noise(self, n: int, generator: torch.Generator | None = None,
                     device: torch.device | str | None = None,
                     truncation: float | None = None) -> torch.Tensor:
        """(n, d_noise) standard normal noise (on ``generator``'s stream when given);
        ``truncation=tau``: each coordinate within [-tau, tau] (:func:`truncated_normal`)."""
        device = device if device is not None else next(self.parameters()).device
        if generator is not None and generator.device != torch.device(device):
            return truncated_normal((n, self.d_noise), truncation, generator).to(device)
        return truncated_normal((n, self.d_noise), truncation, generator, device)


class LatentCritic(nn.Module):
    """latent (B, d_z) -> score (B,): higher = more like the data (a WGAN critic: no
    sigmoid). ``config``: the constructor's arguments."""

    def __init__(self, d_z: int = 256, d_hidden: int = 512, n_hidden: int = 4,
                 slope: float = 0.2):
        super().__init__()
        self.d_z = d_z
        self.config = dict(d_z=d_z, d_hidden=d_hidden, n_hidden=n_hidden, slope=float(slope))
        self.net = mlp(d_z, d_hidden, n_hidden, 1, slope)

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


# --- the release's checkpoints ---------------------------------------------------------

def mlp_config(state: dict[str, torch.Tensor]) -> dict:
    """d_in, d_hidden, n_hidden and d_out of a release MLP state dict (``main.<i>.weight``)."""
    weights = sorted((int(k.split(".")[1]), v) for k, v in state.items()
                     if k.startswith("main.") and k.endswith(".weight"))
    if not weights:
        raise ValueError("no main.<i>.weight tensors: not a release GAN network")
    return dict(d_in=weights[0][1].shape[1], d_hidden=weights[0][1].shape[0],
                n_hidden=len(weights) - 1, d_out=weights[-1][1].shape[0])


def state_dict_from_release(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A release ``netG_state_dict`` / ``netD_state_dict`` -> ours (``main.`` -> ``net.``)."""
    bad = [k for k in state if not k.startswith("main.")]
    if bad:
        raise ValueError(f"not keys of the release's GAN: {', '.join(bad[:5])}")
    return {"net." + k[len("main."):]: v for k, v in state.items()}


def state_dict_to_release(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Ours -> the release's (``net.`` -> ``main.``)."""
    return {"main." + k[len("net."):]: v for k, v in state.items()}


__all__ = ["LatentGenerator", "LatentCritic", "gradient_penalty", "mlp", "mlp_config",
           "check_tau", "truncated_normal",
           "state_dict_from_release", "state_dict_to_release"]
