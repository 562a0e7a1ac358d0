"""The LightningModule that trains the DeepCAD autoencoder.

It receives the network (``deepcad_lit.models.CADTransformer``, the paper's, or
``ReleaseCADTransformer``, the release's: ``net_config["arch"]``) and partial optimizer /
scheduler constructors (Hydra ``_partial_: true``), trains with eq. 3 and scores every stage
with the project's metrics on RELEASE vectors: the network's argmax output is a vector of its
representation (``ours``, ``rel``, ``trans``, ``arcmid``, ``regr``), mapped back by
``representation.decode``, so every variant is scored by the same ACC_cmd / ACC_param.

Logged (per epoch, synchronised across processes): ``train/loss`` (also per step),
``train/loss_cmd``, ``train/loss_args``, ``train/acc_cmd``; ``val/loss``, ``val/acc_cmd``,
``val/acc_param``; the same under ``test/``. Accuracies are fractions in [0, 1].

The accuracies are the release protocol's (``deepcad_lit.data.results``: the raw argmax of
every row against the ground truth's rows, rows after the prediction's own EOS counted). The
test stage decodes as ``task=reconstruct`` does (:meth:`CADAutoencoder.reconstruct`, fp32 with
autocast off), so its ACC is the one ``task=evaluate_ae`` reports for the same checkpoint
whatever ``trainer.precision``; it also logs the strict
reading beside them (``test/acc_cmd_strict``, ``test/acc_param_strict``: the prediction cut at
its own first EOS, the rows after it counted as EOS).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import lightning as L
import numpy as np
import torch

from ..cad import macro
from ..data.variants import get_representation
from ..metrics import CommandAccuracy, ParameterAccuracy
from ..models import CADLoss, CADNetwork, LossMasks, build_network
from .checkpoint_kinds import Checkpoint, CheckpointError, expect

#: How :meth:`CADAutoencoder.decode_vectors` turns z into a vector: ``argmax`` (the paper's)
#: or ``rules`` (ours: the most probable vector that the release's command rules accept).
DECODES = ("argmax", "rules")


class StepOutput(NamedTuple):
    losses: dict[str, torch.Tensor]   # loss, loss_cmd, loss_args (scalars)
    hidden: torch.Tensor              # decoder output (B, L, d), or (T, d) at masks.rows
    cmd_logits: torch.Tensor          # (B, L, 6), or (T, 6) at masks.rows
    masks: LossMasks


class CADAutoencoder(L.LightningModule):
    """Train / validate / test / predict the autoencoder.

    Args:
        net: the network. None rebuilds it from ``net_config`` (what
            ``load_from_checkpoint`` does: the checkpoint keeps the network's config).
        optimizer: ``params -> Optimizer`` (partial), e.g. Adam(lr=1e-3).
        scheduler: ``optimizer -> LRScheduler`` (partial) stepped every optimizer step (the
            linear warm-up), or None.
        representation: the data's representation name; must match the network's size.
        beta: weight of the parameter term of eq. 3.
        tolerance: eta of ACC_param, in levels.
        label_smoothing: of the parameter term's cross-entropy (0: eq. 3 as the paper).
        ordinal_sigma: Gaussian targets over the neighbouring levels for the quantised
            continuous parameters, sigma in levels (0: one-hot, eq. 3; ``models/loss.py``).
        net_config: the network's constructor arguments (filled in from ``net``).
    """

    def __init__(self, net: CADNetwork | None = None,
                 optimizer: Callable[..., torch.optim.Optimizer] | None = None,
                 scheduler: Callable[..., Any] | None = None, representation: str = "ours",
                 beta: float = 2.0, tolerance: float = 3, net_config: Mapping | None = None,
                 label_smoothing: float = 0.0, ordinal_sigma: float = 0.0):
        super().__init__()
        # plain values only, so a checkpoint loads with torch.load(weights_only=True); the
        # optimizer and scheduler factories stay attributes (the run's config records them)
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler"])
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        if net is None:
            if net_config is None:
                raise ValueError("CADAutoencoder needs a network (net) or its net_config")
            net = build_network(net_config)
        self.hparams["net_config"] = dict(net.config)
        self.net = net
        self.representation = get_representation(representation)
        rep = self.representation
        if net.n_args != rep.n_args or net.quantized != rep.quantized:
            raise ValueError(
                f"network (n_args={net.n_args}, quantized={net.quantized}) does not fit "
                f"representation {rep.name!r} (n_args={rep.n_args}, quantized={rep.quantized}); "
                "build it with CADTransformer.from_representation")
        self.loss = CADLoss(rep.cmd_args_mask, beta=beta, quantized=rep.quantized,
                            discrete_args=rep.discrete_args, label_smoothing=label_smoothing,
                            ordinal_sigma=ordinal_sigma)
        # one metric object per stage and quantity (torchmetrics keeps their states apart)
        self.train_acc_cmd = CommandAccuracy()
        self.val_acc_cmd, self.val_acc_param = CommandAccuracy(), ParameterAccuracy(tolerance)
        self.test_acc_cmd, self.test_acc_param = CommandAccuracy(), ParameterAccuracy(tolerance)
        self.test_acc_cmd_strict = CommandAccuracy()
        self.test_acc_param_strict = ParameterAccuracy(tolerance)

    @classmethod
    def from_release(cls, path) -> "CADAutoencoder":
        """The module of a DeepCAD release autoencoder file (``ckpt_epoch1000.pth``, read
        with ``weights_only=True``): the ``release`` architecture, in eval mode, fp32.
        ``encode(command, args)`` gives z (B, 256), ``net.decode(z)`` the logits and
        ``reconstruct(command, args)`` the release's vectors (B, 60, 17)."""
        return release_autoencoder_module(expect(path, ("release_autoencoder",), "path"))

    # --- the network -----------------------------------------------------------------
    def forward(self, command: torch.Tensor, args: torch.Tensor):
        """(command (B, L), args (B, L, n)) -> (command logits, parameter output)."""
        return self.net(command, args)

    def encode(self, command: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """(B, L), (B, L, n) in the representation -> z (B, d_z)."""
        return self.net.encode(command, args)

    @torch.no_grad()
    def decode_vectors(self, z: torch.Tensor, decode: str = "argmax") -> torch.Tensor:
        """z (B, d_z) -> release vectors (B, L, 17) int64, decoded from the representation.

        ``decode`` (:data:`DECODES`): ``argmax`` (the paper's: every row's most probable
        command and parameters, EOS-padded as the network wrote it) or ``rules`` (ours: the
        most probable vector whose commands pass the release's command rules,
        :func:`~deepcad_lit.lit.decoding.decode_rules`)."""
        if decode == "argmax":
            return self._to_release(*self.net.predict(z, self.loss.cmd_args_mask))
        if decode == "rules":
            from .decoding import decode_rules
            return decode_rules(self, z)
        raise ValueError(f"decode={decode!r}: expected one of {', '.join(DECODES)}")

    @torch.no_grad()
    def reconstruct(self, command: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """Encode and decode: representation arrays -> release vectors (B, L, 17) int64."""
        return self.decode_vectors(self.encode(command, args))

    def _to_release(self, command: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """Representation arrays (B, L), (B, L, n) -> release vectors (B, L, 17) int64.

        ``representation.decode`` is numpy, one model at a time (on the CPU)."""
        arrays = torch.cat([command.unsqueeze(-1).to(args.dtype), args], dim=-1).cpu().numpy()
        out = np.stack([self._decode_one(a) for a in arrays]) if len(arrays) else \
            np.zeros((0, arrays.shape[1], macro.N_COLS), dtype=np.int64)
        return torch.from_numpy(out).to(command.device)

    def _decode_one(self, array: np.ndarray) -> np.ndarray:
        vec = self.representation.decode(array)
        if len(vec) < len(array):                 # keep the padded length
            vec = macro.pad_vector(vec, len(array))
        return vec

    def _release_gt(self, batch: Mapping) -> torch.Tensor:
        """The ground truth as release vectors: the batch's ``vec`` where the data gives it,
        else the batch decoded (exact for the lossless representations; for ``arcmid`` the
        decoded gt, so the loss of the representation itself is not counted)."""
        if "vec" in batch:
            return batch["vec"]
        return self._to_release(batch["command"], batch["args"])

    # --- steps -----------------------------------------------------------------------
    def model_step(self, batch: Mapping, rows_only: bool = False) -> StepOutput:
        """Eq. 3 on a batch.

        The decoder output and command logits are (B, L, ...) -- or, with ``rows_only``
        (training), only the rows the loss scores (``masks.rows``), packed (T, ...): the last
        decoder block then skips the rest. The parameter head is evaluated at the scored
        parameters only.
        """
        command, args = batch["command"], batch["args"]
        masks = self.loss.masks(command)
        z = self.net.encode(command, args)
        if rows_only:
            hidden = self.net.decode_hidden(z, masks.rows)
            arg_mask = masks.args[masks.rows]
        else:
            hidden, arg_mask = self.net.decode_hidden(z), masks.args
        cmd_logits = self.net.command_logits(hidden)
        args_out = self.net.args_logits(hidden, arg_mask)
        losses = self.loss(cmd_logits, args_out, command, args, masks)
        return StepOutput(losses, hidden, cmd_logits, masks)

    def _log_losses(self, stage: str, losses: dict, batch_size: int, on_step: bool) -> None:
        for name in ("loss", "loss_cmd", "loss_args"):
            self.log(f"{stage}/{name}", losses[name], on_step=on_step and name == "loss",
                     on_epoch=True, prog_bar=name == "loss", sync_dist=True,
                     batch_size=batch_size)

    def training_step(self, batch: Mapping, batch_idx: int):
        n = len(batch["command"])
        if n == 0:                                 # every item of the batch was unreadable
            return None
        out = self.model_step(batch, rows_only=True)
        self._log_losses("train", out.losses, n, on_step=True)
        command = batch["command"]
        pred_cmd = command.clone()            # ACC_cmd reads only the rows the loss scores
        pred_cmd[out.masks.rows] = out.cmd_logits.detach().argmax(-1)
        self.train_acc_cmd.update(pred_cmd.unsqueeze(-1), command.unsqueeze(-1))
        self.log("train/acc_cmd", self.train_acc_cmd, on_step=False, on_epoch=True,
                 prog_bar=True, sync_dist=True, batch_size=n)
        return out.losses["loss"]

    def _eval_step(self, stage: str, batch: Mapping) -> None:
        n = len(batch["command"])
        if n == 0:
            return
        out = self.model_step(batch)
        self._log_losses(stage, out.losses, n, on_step=False)
        if stage == "test":
            # the tables' ACC: the argmax as task=reconstruct decodes it (fp32, autocast off),
            # so one checkpoint has one ACC whatever trainer.precision
            with torch.autocast(self.device.type, enabled=False):
                pred = self.reconstruct(batch["command"], batch["args"])
        else:
            pred = self._to_release(*self.net.predict_from_hidden(out.hidden,
                                                                  self.loss.cmd_args_mask))
        gt = self._release_gt(batch)
        acc_cmd, acc_param = getattr(self, f"{stage}_acc_cmd"), getattr(self, f"{stage}_acc_param")
        acc_cmd.update(pred, gt)
        acc_param.update(pred, gt)
        self.log(f"{stage}/acc_cmd", acc_cmd, on_epoch=True, prog_bar=True, sync_dist=True,
                 batch_size=n)
        self.log(f"{stage}/acc_param", acc_param, on_epoch=True, prog_bar=True,
                 sync_dist=True, batch_size=n)
        if stage == "test":                    # the strict reading, beside the release's
            strict = _cut_at_own_eos(pred)
            self.test_acc_cmd_strict.update(strict, gt)
            self.test_acc_param_strict.update(strict, gt)
            self.log("test/acc_cmd_strict", self.test_acc_cmd_strict, on_epoch=True,
                     sync_dist=True, batch_size=n)
            self.log("test/acc_param_strict", self.test_acc_param_strict, on_epoch=True,
                     sync_dist=True, batch_size=n)

    def validation_step(self, batch: Mapping, batch_idx: int) -> None:
        self._eval_step("val", batch)

    def test_step(self, batch: Mapping, batch_idx: int) -> None:
        self._eval_step("test", batch)

    def predict_step(self, batch: Mapping, batch_idx: int, dataloader_idx: int = 0) -> dict:
        """-> ``id`` (list), ``z`` (B, d_z) and ``vectors`` (B, L, 17) int64 release vectors."""
        z = self.encode(batch["command"], batch["args"])
        return {"id": list(batch.get("id", [])), "z": z, "vectors": self.decode_vectors(z)}

    # --- optimisation ----------------------------------------------------------------
    def configure_optimizers(self):
        if self.optimizer_factory is None:
            raise ValueError("CADAutoencoder has no optimizer (model.optimizer) to train with")
        optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1}}


    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None,
                                    gradient_clip_algorithm=None) -> None:
        """The trainer's clipping (``gradient_clip_val``), done here for bf16-mixed too.

        Lightning's mixed-precision plugin refuses to clip for a fused optimizer (it assumes
        a gradient scaler that the fused step unscales). bf16 autocast has no scaler, so the
        gradients are already true and clipping them is the same as in fp32; 16-mixed (with a
        scaler) keeps Lightning's check.
        """
        precision = str(getattr(self.trainer, "precision", ""))
        if not gradient_clip_val or not precision.startswith("bf16"):
            return super().configure_gradient_clipping(optimizer, gradient_clip_val,
                                                       gradient_clip_algorithm)
        if gradient_clip_algorithm in (None, "norm"):
            torch.nn.utils.clip_grad_norm_(self.parameters(), float(gradient_clip_val))
        else:
            torch.nn.utils.clip_grad_value_(self.parameters(), float(gradient_clip_val))


def _cut_at_own_eos(vectors: torch.Tensor) -> torch.Tensor:
    """(B, L, C) release vectors with every row after each one's first EOS made an EOS row
    (the strict protocol's reading of a prediction)."""
    is_eos = (vectors[..., 0] == macro.EOS_IDX).long()
    after = (is_eos.cumsum(dim=1) - is_eos) > 0
    out = vectors.clone()
    out[after] = macro.PAD_VAL
    out[..., 0][after] = macro.EOS_IDX
    return out


def release_autoencoder_module(ckpt: Checkpoint):
    """The CADAutoencoder of a release autoencoder file (the ``release`` architecture, its
    sizes read from the tensors), in eval mode, fp32."""
    from ..models.release import (ReleaseCADTransformer, release_config,
                                  state_dict_from_release)

    state = ckpt.state["model_state_dict"]
    sizes = release_config(state)
    n_args = sizes.pop("n_args")
    if n_args != macro.N_ARGS:
        raise CheckpointError(f"{ckpt.path}: a release autoencoder of {n_args} parameters a "
                              f"row; the release's vectors have {macro.N_ARGS}")
    net = ReleaseCADTransformer.from_representation("ours", **sizes)
    net.load_state_dict(state_dict_from_release(state))
    module = CADAutoencoder(net=net, representation="ours")
    return module.float().eval()


__all__ = ["CADAutoencoder", "DECODES", "release_autoencoder_module"]
