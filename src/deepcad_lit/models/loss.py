"""The reconstruction loss of DeepCAD (paper eq. 3) with the masks of format.md section 7.

    L = sum_i CE(t_hat_i, t_i) + beta * sum_i sum_j CE(p_hat_ij, p_ij),   beta = 2

- the command term covers the rows up to and including the first EOS of the ground truth;
- the parameter term covers the parameters that the ground truth's command uses
  (``cmd_args_mask[t_i]``), so unused (-1) parameters and padding rows add nothing.

Each sum is taken as a mean over its terms (the number of scored rows, resp. parameters), so the
learning rate does not depend on batch size or sequence length; beta weighs the two means.

Regression (Alt-Regr, supplement): continuous parameters by MSE on their values in [-1, 1],
the discrete ones (f, b, u) by cross-entropy, both inside the parameter term.

Ordinal targets (``ordinal_sigma`` > 0; not the paper's eq. 3, off by default): a quantised
continuous parameter's target is a Gaussian over the levels around the true one (sigma in
levels, cut to the 256 levels and renormalised) in place of one-hot, and its term is the KL
divergence from that target (its cross-entropy less the target's entropy, so a perfect
prediction still scores 0 and the loss stays comparable with eq. 3's). One-hot cross-entropy
counts a neighbouring level as wrong as a far one, while ACC_param tolerates 3 levels either
way and the Chamfer distance rewards nearness. The discrete parameters (f, b, u) keep one-hot.
The argmax of the prediction stays the decoded level.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .autoencoder import valid_rows


class LossMasks(NamedTuple):
    rows: torch.Tensor     # (B, L) bool: rows up to and including the first EOS
    args: torch.Tensor     # (B, L, n) bool: the parameters the gt command uses, in those rows


class CADLoss(nn.Module):
    """Eq. 3.

    Args:
        cmd_args_mask: (n_commands, n_args) bool, the parameters each command uses (from the
            representation).
        beta: weight of the parameter term.
        quantized: False for the regression representation.
        discrete_args: the discrete parameters' indices (regression, and ordinal targets:
            these stay one-hot).
        label_smoothing: of the quantised parameters' 257-way cross-entropy (0: the paper's
            eq. 3); a regulariser for small data, the commands' term is left as it is.
        ordinal_sigma: the width, in levels, of the quantised continuous parameters' Gaussian
            targets (0: one-hot, the paper's eq. 3; module doc).
    """

    def __init__(self, cmd_args_mask, beta: float = 2.0, quantized: bool = True,
                 discrete_args: tuple[int, ...] | list[int] = (), label_smoothing: float = 0.0,
                 ordinal_sigma: float = 0.0):
        super().__init__()
        mask = torch.as_tensor(cmd_args_mask, dtype=torch.bool)
        self.register_buffer("cmd_args_mask", mask, persistent=False)
        discrete = torch.zeros(mask.shape[1], dtype=torch.bool)
        discrete[list(discrete_args)] = True
        self.register_buffer("discrete", discrete, persistent=False)
        self.beta, self.quantized = beta, quantized
        self.label_smoothing = float(label_smoothing)
        self.ordinal_sigma = float(ordinal_sigma)
        if self.ordinal_sigma < 0:
            raise ValueError(f"ordinal_sigma must be >= 0, got {ordinal_sigma}")
        if self.ordinal_sigma > 0 and not quantized:
            raise ValueError("ordinal_sigma is for quantised parameters (not the regression "
                             "representation, whose values are regressed): set "
                             "model.ordinal_sigma=0")
        if self.ordinal_sigma > 0 and not len(discrete_args):
            raise ValueError("ordinal_sigma needs discrete_args (the parameters that keep "
                             "one-hot targets: f, b, u)")
        if self.ordinal_sigma > 0 and self.label_smoothing > 0:
            raise ValueError("ordinal_sigma and label_smoothing are two targets for the same "
                             "term: set one of them")
        if self.ordinal_sigma > 0:
            target, entropy = ordinal_targets(self.ordinal_sigma)
            self.register_buffer("ordinal_target", target, persistent=False)
            self.register_buffer("ordinal_entropy", entropy, persistent=False)

    def masks(self, command: torch.Tensor) -> LossMasks:
        """command (B, L) int -> the rows and parameters that the loss scores."""
        rows = valid_rows(command)
        return LossMasks(rows, self.cmd_args_mask[command.long()] & rows.unsqueeze(-1))

    def forward(self, cmd_logits: torch.Tensor, args_out: torch.Tensor, command: torch.Tensor,
                args: torch.Tensor, masks: LossMasks | None = None) -> dict[str, torch.Tensor]:
        """
        Args:
            cmd_logits: (B, L, n_commands), or (T, n_commands) already taken at ``masks.rows``
                (``CADTransformer.decode_hidden(z, masks.rows)``).
            args_out: (B, L, n, n_out) the full parameter head, or (K, n_out) already taken at
                ``masks.args`` (``CADTransformer.args_logits(hidden, masks.args)``).
            command: (B, L) int, the ground truth.
            args: (B, L, n) the ground truth (int levels with -1 unused; float for regression).
            masks: from ``self.masks(command)`` (computed here when omitted).

        Returns:
            dict of scalar tensors ``loss`` (the total), ``loss_cmd``, ``loss_args``.
        """
        if masks is None:
            masks = self.masks(command)
        if cmd_logits.dim() > 2:
            cmd_logits = cmd_logits[masks.rows]
        loss_cmd = F.cross_entropy(cmd_logits.float(), command[masks.rows].long())
        if args_out.dim() > 2:
            args_out = args_out[masks.args]
        target = args[masks.args]
        if self.quantized and self.ordinal_sigma > 0:
            is_discrete = self.discrete.expand_as(masks.args)[masks.args]
            loss_args = self._ordinal(args_out.float(), target.long() + 1, is_discrete)
        elif self.quantized:   # sum / count rather than mean: a batch of no parameters gives 0
            loss_args = (F.cross_entropy(args_out.float(), target.long() + 1, reduction="sum",
                                         label_smoothing=self.label_smoothing)
                         / max(int(target.numel()), 1))
        else:
            is_discrete = self.discrete.expand_as(masks.args)[masks.args]
            loss_args = self._regression(args_out.float(), target, is_discrete)
        return {"loss": loss_cmd + self.beta * loss_args, "loss_cmd": loss_cmd,
                "loss_args": loss_args}

    def _ordinal(self, logits: torch.Tensor, cls: torch.Tensor, is_discrete: torch.Tensor
                 ) -> torch.Tensor:
        """Mean over the used parameters of KL(Gaussian target || softmax) for the continuous
        ones and cross-entropy (one-hot) for the discrete ones; ``cls`` = level + 1."""
        logp = torch.log_softmax(logits, dim=-1)
        hard = -logp.gather(-1, cls.unsqueeze(-1)).squeeze(-1)
        soft = -(self.ordinal_target[cls] * logp).sum(-1) - self.ordinal_entropy[cls]
        return torch.where(is_discrete, hard, soft).sum() / max(int(cls.numel()), 1)

    @staticmethod
    def _regression(out: torch.Tensor, target: torch.Tensor, is_discrete: torch.Tensor
                    ) -> torch.Tensor:
        """Mean over the used parameters of MSE (continuous) and CE (discrete) terms."""
        n = max(int(target.numel()), 1)
        cont = ~is_discrete
        mse = F.mse_loss(out[cont, 0], target[cont].float(), reduction="sum")
        ce = F.cross_entropy(out[is_discrete, 1:], target[is_discrete].long(), reduction="sum")
        return (mse + ce) / n


def ordinal_targets(sigma: float, levels: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gaussian targets of every class and their entropies.

    Returns ``target`` (levels + 1, levels + 1): row ``c`` is the target of class ``c`` (= level
    c - 1): ``exp(-(k - c)^2 / (2 sigma^2))`` over the classes 1..levels, 0 on class 0 (unused),
    normalised; row 0 is one-hot on class 0. And ``entropy`` (levels + 1,) of each row.

    >>> t, h = ordinal_targets(1.0)
    >>> t.shape, bool(torch.allclose(t.sum(-1), torch.ones(257)))
    (torch.Size([257, 257]), True)
    >>> int(t[100].argmax()), round(float(t[100, 99] / t[100, 100]), 4)   # exp(-1/2)
    (100, 0.6065)
    >>> float(t[1, 0]), bool(t[1, 1] > t[100, 100])     # cut at the first level, renormalised
    (0.0, True)
    """
    k = torch.arange(levels + 1, dtype=torch.float64)
    d = k.unsqueeze(0) - k.unsqueeze(1)
    w = torch.exp(-0.5 * (d / float(sigma)) ** 2)
    w[:, 0] = 0.0
    w[0] = 0.0
    w[0, 0] = 1.0
    target = w / w.sum(-1, keepdim=True)
    entropy = -(target * torch.log(target.clamp_min(1e-300))).sum(-1)
    return target.float(), entropy.float()
