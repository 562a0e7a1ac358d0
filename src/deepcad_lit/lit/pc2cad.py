"""The LightningModule of point cloud to CAD: PointNet++ regresses the frozen autoencoder's z.

Training (the supplement): the autoencoder encodes each model's vector into z (eval mode,
no gradients: its target); the PointNet++ encoder maps the model's point cloud to z_hat;
the loss is MSE(z_hat, z). Adam 1e-4, batch 128, 200 epochs as the full schedule. At
inference the autoencoder's decoder turns z_hat into a CAD vector. ``decoder_loss`` (ours,
off by default) adds the decoder's own cross-entropy of z_hat against the ground truth;
``validity_weight`` (ours, off by default) adds ``-log P(valid)`` of the commands the frozen
decoder makes of z_hat (:func:`~deepcad_lit.models.validity.syntax_nll`, the release's
command rules: the latent GAN's term), since a prediction that breaks them builds
nothing however close its z is.

The autoencoder is a submodule (it moves with the module, and decodes in validation) but
its weights are not in this module's checkpoint: the checkpoint records the autoencoder
checkpoint's path and SHA-256 (``ae_ckpt``, ``ae_sha256``, plain strings) and the encoder's
config (``net_config``), so ``PointCloudEncoderModule.load_from_checkpoint(path)`` alone
restores both (the autoencoder is found at its recorded path and checked against its hash;
``ae_ckpt=OTHER`` points elsewhere, the hash still has to match). Checkpoints load with
torch's ``weights_only=True``.

The frame (``cloud_frame``, :mod:`deepcad_lit.cad.frame`): the frame of the clouds the
encoder learns from (``bbox`` or ``dataset``), recorded in the hyperparameters so that
``task=pc2cad`` and ``task=evaluate_pc2cad`` give it clouds in the same frame. A checkpoint that does not
record one was trained before the option, on clouds in the dataset frame, and loads as such.

Logged: ``train/mse`` (per step and epoch), ``val/mse`` every validation (and
``train/decoder_ce``, ``val/decoder_ce`` with ``decoder_loss``; ``train/syntax_valid``,
the mean P(valid), with ``validity_weight``); every
``acc_every_n_epochs`` epochs (and on the last) ``val/acc_cmd`` / ``val/acc_param`` through the
decoder, against the release vectors of the batch; ``test/mse``, ``test/acc_cmd``,
``test/acc_param`` on every test run. Accuracies are fractions in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F

from ..cad.frame import DATASET, check_frame
from ..metrics import CommandAccuracy, ParameterAccuracy
from ..models.pointnet2 import PointNet2Encoder
from ..models.validity import syntax_nll
from .frozen import AutoencoderRef, load_frozen_autoencoder

AE_PREFIX = "ae."


class PointCloudEncoderModule(L.LightningModule):
    """Train / validate / test / predict the point-cloud encoder.

    Args:
        ae_ckpt: the autoencoder checkpoint (of ``task=train``) whose z is the target.
        ae_sha256: its hash (None: computed now; a checkpoint of this module always has it).
        net: the encoder, or a factory ``out_dim -> encoder`` (Hydra ``_partial_: true``: the
            latent size comes from the autoencoder). None rebuilds it from ``net_config``.
        optimizer: ``params -> Optimizer`` (partial), e.g. Adam(lr=1e-4).
        scheduler: ``optimizer -> LRScheduler`` (partial, stepped per epoch) or None.
        use_normals: feed the normals to the encoder beside the points (its ``in_features``
            must be 3); default False (xyz only: a scan has no normals).
        acc_every_n_epochs: decode and score val ACC every this many epochs.
        tolerance: eta of ACC_param, in levels.
        decoder_loss: the weight of a second loss term, the frozen autoencoder's own
            cross-entropy (eq. 3) of decoding z_hat against the model's ground truth
            (gradients through the frozen decoder into z_hat: the directions of z the
            decoder is sensitive to count more); 0 (default): MSE to z alone, the supplement.
        validity_weight: the weight of ``-log P(valid)`` of the decoded commands of z_hat
            under the release's command rules (module doc; gradients through the frozen
            decoder); 0 (default): none, the supplement.
        cloud_frame: the frame of the clouds it reads (module doc); the default,
            ``dataset``, is what a checkpoint without the key was trained on
            (``task=train_pc2cad`` passes its ``points.frame``; not ``frame``, a name
            Lightning leaves out of the hyperparameters).
        net_config: the encoder's constructor arguments (filled in from ``net``).
        ae: an autoencoder module to use as it is (tests; not recorded beyond its path).
    """

    def __init__(self, ae_ckpt: str, ae_sha256: str | None = None,
                 net: PointNet2Encoder | Callable[..., PointNet2Encoder] | None = None,
                 optimizer: Callable[..., torch.optim.Optimizer] | None = None,
                 scheduler: Callable[..., Any] | None = None, use_normals: bool = False,
                 acc_every_n_epochs: int = 5, tolerance: float = 3,
                 decoder_loss: float = 0.0, validity_weight: float = 0.0,
                 cloud_frame: str = DATASET,
                 net_config: Mapping | None = None, ae=None):
        super().__init__()
        self.cloud_frame = check_frame(cloud_frame, "cloud_frame")
        for name, value in (("decoder_loss", decoder_loss), ("validity_weight", validity_weight)):
            if not float(value) >= 0:
                raise ValueError(f"{name}={value}: expected a weight >= 0 (0: off)")
        if ae is None:                    # an autoencoder: task=train's or the release's
            from .checkpoint_kinds import AUTOENCODERS, expect
            expect(ae_ckpt, AUTOENCODERS, "ae_ckpt")
        ref = AutoencoderRef.of(ae_ckpt)
        if ae_sha256 is not None and ae_sha256 != ref.sha256:
            # the recorded hash rules: load_frozen_autoencoder raises, naming both
            load_frozen_autoencoder(ref.path, ae_sha256)
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler", "ae"])
        self.hparams["ae_ckpt"], self.hparams["ae_sha256"] = ref.path, ref.sha256
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.ae = ae if ae is not None else load_frozen_autoencoder(ref.path, ref.sha256)
        self.ae.eval()
        self.ae.requires_grad_(False)
        d_z = int(self.ae.net.config["d_z"])
        if net is None:
            if net_config is None:
                raise ValueError("PointCloudEncoderModule needs a network (net) or its net_config")
            net = PointNet2Encoder(**dict(net_config))
        elif not isinstance(net, torch.nn.Module):          # a factory of the latent size
            net = net(out_dim=d_z)
        if net.out_dim != d_z:
            raise ValueError(f"the encoder makes {net.out_dim}-d latents; the autoencoder "
                             f"{ref.path} has d_z = {d_z}")
        want = 3 if use_normals else 0
        if net.in_features != want:
            raise ValueError(f"use_normals={use_normals} needs an encoder with in_features="
                             f"{want}, not {net.in_features}")
        self.net = net
        self.hparams["net_config"] = _plain_config(net.config)
        self.use_normals = bool(use_normals)
        self.acc_every_n_epochs = max(1, int(acc_every_n_epochs))
        self.decoder_loss_weight = float(decoder_loss)
        self.validity_weight = float(validity_weight)
        self._z_cache: dict[str, torch.Tensor] = {}
        self.val_acc_cmd, self.val_acc_param = CommandAccuracy(), ParameterAccuracy(tolerance)
        self.test_acc_cmd, self.test_acc_param = CommandAccuracy(), ParameterAccuracy(tolerance)

    # --- the frozen autoencoder stays frozen ---------------------------------------------
    def train(self, mode: bool = True):
        super().train(mode)
        self.ae.eval()                  # no dropout in the targets or the decoding
        return self

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Leave the autoencoder's weights out: the checkpoint records where they are."""
        state = checkpoint.get("state_dict", {})
        for key in [k for k in state if k.startswith(AE_PREFIX)]:
            del state[key]

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        """Put the autoencoder's weights (loaded from ``ae_ckpt``) back for the strict load."""
        state = checkpoint.setdefault("state_dict", {})
        for key, value in self.ae.state_dict().items():
            state.setdefault(AE_PREFIX + key, value)

    # --- the network -----------------------------------------------------------------
    def cloud_input(self, points: torch.Tensor) -> torch.Tensor:
        """(B, N, 6) points + normals (or (B, N, 3)) -> what the encoder reads."""
        if self.use_normals:
            if points.shape[-1] < 6:
                raise ValueError("this encoder reads normals, and the cloud has none")
            return points[..., :6]
        return points[..., :3]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """(B, N, 3 or 6) -> z_hat (B, d_z)."""
        return self.net(self.cloud_input(points))

    @torch.no_grad()
    def decode_vectors(self, z: torch.Tensor, decode: str = "argmax") -> torch.Tensor:
        """z (B, d_z) -> release vectors (B, 60, 17) int64, through the autoencoder, decoded
        by ``decode`` (``argmax``, the paper's; ``rules``: the most probable vector that the
        release's command rules accept; :meth:`CADAutoencoder.decode_vectors`)."""
        return self.ae.decode_vectors(z, decode)

    @torch.no_grad()
    def target(self, batch: Mapping) -> torch.Tensor:
        """The autoencoder's z of the batch's vectors (B, d_z), memoised by id (the
        autoencoder is frozen and in eval mode: an id's z never changes). Only the ids not
        seen yet are encoded: a batch that mixes known real models with new procedural ones
        (``points.mix``) encodes the new ones alone, each once a run."""
        ids = list(batch.get("id", []))
        new = [k for k, i in enumerate(ids) if i not in self._z_cache]
        if ids and not new:
            return torch.stack([self._z_cache[i] for i in ids]).to(self.device)
        command, args = batch["command"], batch["args"]
        if not ids or len(new) == len(ids):          # all new: the batch's own z
            z = self.ae.encode(command, args)
            for i, zi in zip(ids, z):
                self._z_cache[i] = zi.detach().cpu()
            return z
        rows = torch.as_tensor(new, device=command.device)
        for k, zi in zip(new, self.ae.encode(command[rows], args[rows])):
            self._z_cache[ids[k]] = zi.detach().cpu()
        return torch.stack([self._z_cache[i] for i in ids]).to(self.device)

    def decoder_cross_entropy(self, z_hat: torch.Tensor, batch: Mapping) -> torch.Tensor:
        """The autoencoder's loss (eq. 3) of decoding ``z_hat`` against the batch's ground
        truth; differentiable in ``z_hat`` (the decoder's weights stay frozen)."""
        return self.decoder_terms(z_hat, batch, validity=False)[0]

    def decoder_terms(self, z_hat: torch.Tensor, batch: Mapping, *, ce: bool = True,
                      validity: bool = True) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """What the frozen decoder makes of ``z_hat``, from one pass of it: the cross-entropy
        of :meth:`decoder_cross_entropy` (``ce``) and the per-model ``-log P(valid)`` (B,) of
        its commands (``validity``; every row's, not only those the loss scores); None for
        each not asked. Differentiable in ``z_hat``."""
        command, args = batch["command"], batch["args"]
        net, loss = self.ae.net, self.ae.loss
        masks = loss.masks(command) if ce else None
        nll = None
        if validity:
            hidden = net.decode_hidden(z_hat)                     # (B, L, d): every row
            nll = syntax_nll(net.command_logits(hidden))
            hidden = hidden[masks.rows] if ce else None
        else:
            hidden = net.decode_hidden(z_hat, masks.rows) if ce else None
        if not ce:
            return None, nll
        value = loss(net.command_logits(hidden),
                     net.args_logits(hidden, masks.args[masks.rows]), command, args,
                     masks)["loss"]
        return value, nll

    # --- steps -----------------------------------------------------------------------
    def training_step(self, batch: Mapping, batch_idx: int):
        n = len(batch["command"])
        if n == 0:
            return None
        z_hat = self(batch["points"])
        loss = mse = F.mse_loss(z_hat, self.target(batch))
        self.log("train/mse", mse, on_step=True, on_epoch=True, prog_bar=True,
                 sync_dist=True, batch_size=n)
        if self.decoder_loss_weight or self.validity_weight:
            ce, nll = self.decoder_terms(z_hat, batch, ce=bool(self.decoder_loss_weight),
                                         validity=bool(self.validity_weight))
            if ce is not None:
                self.log("train/decoder_ce", ce, on_step=False, on_epoch=True,
                         sync_dist=True, batch_size=n)
                loss = loss + self.decoder_loss_weight * ce
            if nll is not None:
                self.log("train/syntax_valid", torch.exp(-nll.detach()).mean(),
                         on_step=False, on_epoch=True, sync_dist=True, batch_size=n)
                loss = loss + self.validity_weight * nll.mean()
        return loss

    def _score_now(self, stage: str) -> bool:
        if stage != "val" or self.trainer is None or self.trainer.sanity_checking:
            return stage != "val"
        epoch = self.current_epoch + 1
        last = self.trainer.max_epochs is not None and epoch >= self.trainer.max_epochs
        return epoch % self.acc_every_n_epochs == 0 or last

    def _eval_step(self, stage: str, batch: Mapping) -> None:
        n = len(batch["command"])
        if n == 0:
            return
        z_hat = self(batch["points"])
        loss = F.mse_loss(z_hat, self.target(batch))
        self.log(f"{stage}/mse", loss, on_epoch=True, prog_bar=True, sync_dist=True,
                 batch_size=n)
        if self.decoder_loss_weight:
            self.log(f"{stage}/decoder_ce", self.decoder_cross_entropy(z_hat, batch),
                     on_epoch=True, sync_dist=True, batch_size=n)
        if self._score_now(stage):
            pred, gt = self.decode_vectors(z_hat), batch["vec"]
            acc_cmd = getattr(self, f"{stage}_acc_cmd")
            acc_param = getattr(self, f"{stage}_acc_param")
            acc_cmd.update(pred, gt)
            acc_param.update(pred, gt)
            self.log(f"{stage}/acc_cmd", acc_cmd, on_epoch=True, prog_bar=True,
                     sync_dist=True, batch_size=n)
            self.log(f"{stage}/acc_param", acc_param, on_epoch=True, prog_bar=True,
                     sync_dist=True, batch_size=n)

    def validation_step(self, batch: Mapping, batch_idx: int) -> None:
        self._eval_step("val", batch)

    def test_step(self, batch: Mapping, batch_idx: int) -> None:
        self._eval_step("test", batch)

    def predict_step(self, batch: Mapping, batch_idx: int, dataloader_idx: int = 0) -> dict:
        """-> ``id`` (list), ``z`` (B, d_z) and ``vectors`` (B, 60, 17) int64."""
        z = self(batch["points"])
        return {"id": list(batch.get("id", [])), "z": z, "vectors": self.decode_vectors(z)}

    # --- optimisation ----------------------------------------------------------------
    def configure_optimizers(self):
        if self.optimizer_factory is None:
            raise ValueError("PointCloudEncoderModule has no optimizer (model.optimizer)")
        optimizer = self.optimizer_factory(params=self.net.parameters())
        if self.scheduler_factory is None:
            return optimizer
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": self.scheduler_factory(optimizer=optimizer),
                                 "interval": "epoch"}}


def _plain_config(config: Mapping) -> dict:
    """Lists and plain numbers only (checkpoint hyperparameters load with weights_only)."""
    return {k: ([list(x) if isinstance(x, (list, tuple)) else x for x in v]
                if isinstance(v, (list, tuple)) else v) for k, v in config.items()}


__all__ = ["PointCloudEncoderModule"]
