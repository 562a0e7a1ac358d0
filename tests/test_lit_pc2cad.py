"""The point-cloud encoder's LightningModule: it regresses the frozen autoencoder's z (the
autoencoder untouched and in eval mode throughout), records the autoencoder by path and
hash, and comes back from its checkpoint alone (weights_only loads included)."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro as M
from deepcad_lit.lit import CADAutoencoder, PointCloudEncoderModule
from deepcad_lit.lit.frozen import AutoencoderMismatchError, file_sha256
from deepcad_lit.models import PointNet2Encoder
from deepcad_lit.models.autoencoder import CADTransformer

NET = dict(centres=(64, 32, 16), radii=(0.1, 0.2, 0.4), k=8,
           mlps=((8, 8, 16), (16, 16, 32), (32, 32, 64), (64, 64, 128)), head=(64,))
D_Z = 16


def _trainer(tmp_path, **kw) -> L.Trainer:
    opts = dict(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path)
    return L.Trainer(**{**opts, **kw})


@pytest.fixture(scope="module")
def ae_ckpt(tmp_path_factory):
    """A (small, untrained) autoencoder checkpoint: its z is a fixed function of the input."""
    torch.manual_seed(0)
    model = CADAutoencoder(CADTransformer(d_model=32, n_heads=2, n_layers_enc=1,
                                          n_layers_dec=1, dim_ff=32, d_z=D_Z, arg_embed_dim=8))
    trainer = _trainer(tmp_path_factory.getbasetemp())
    trainer.strategy.connect(model)
    path = tmp_path_factory.mktemp("ae") / "ae.ckpt"
    trainer.save_checkpoint(path)
    return path


def _batch(n: int = 6, n_points: int = 128, seed: int = 0) -> dict:
    """A batch of the data contract: a few valid vectors and their clouds."""
    rng = np.random.default_rng(seed)
    vec = np.full((n, M.MAX_TOTAL_LEN, M.N_COLS), M.PAD_VAL, dtype=np.int64)
    vec[:, :, 0] = M.EOS_IDX
    for i in range(n):                      # SOL, a circle, an extrusion, EOS
        vec[i, 0, 0] = M.SOL_IDX
        vec[i, 1, 0] = M.CIRCLE_IDX
        vec[i, 1, M.COL["x"]], vec[i, 1, M.COL["y"]] = 128, 128
        vec[i, 1, M.COL["r"]] = 20 + 10 * i
        vec[i, 2, 0] = M.EXT_IDX
        vec[i, 2, 1 + 4:] = rng.integers(0, 256, M.N_COLS - 5)
    command = torch.as_tensor(vec[:, :, 0])
    args = torch.as_tensor(vec[:, :, 1:])
    points = torch.rand(n, n_points, 6, generator=torch.Generator().manual_seed(seed)) - 0.5
    return {"command": command, "args": args, "vec": torch.as_tensor(vec), "points": points,
            "id": [f"0000/{i:08d}" for i in range(n)]}


def _module(ae_ckpt, **kw) -> PointCloudEncoderModule:
    torch.manual_seed(1)
    factory = lambda out_dim: PointNet2Encoder(out_dim=out_dim, **NET)   # noqa: E731
    return PointCloudEncoderModule(
        str(ae_ckpt), net=factory,
        optimizer=lambda params: torch.optim.Adam(params, lr=3e-3), **kw)


class _Loader(torch.utils.data.Dataset):
    def __init__(self, batch):
        self.batch = batch

    def __len__(self):
        return 1

    def __getitem__(self, i):
        return self.batch


def _loader(batch):
    return torch.utils.data.DataLoader(_Loader(batch), batch_size=None)


def test_training_regresses_the_frozen_autoencoders_z(ae_ckpt, tmp_path):
    batch = _batch()
    model = _module(ae_ckpt)
    assert model.net.out_dim == D_Z                     # sized from the autoencoder
    ae_before = {k: v.clone() for k, v in model.ae.state_dict().items()}
    z = model.ae.encode(batch["command"], batch["args"])
    with torch.no_grad():
        model.eval()
        first = torch.nn.functional.mse_loss(model(batch["points"]), z).item()
    trainer = _trainer(tmp_path, max_epochs=25, limit_val_batches=0)
    trainer.fit(model, train_dataloaders=_loader(batch))
    model.eval()
    with torch.no_grad():
        last = torch.nn.functional.mse_loss(model(batch["points"]), z).item()
    assert last < 0.3 * first
    assert not model.ae.training                        # kept in eval mode while training
    for k, v in model.ae.state_dict().items():
        torch.testing.assert_close(v, ae_before[k], rtol=0, atol=0)
    assert all(not p.requires_grad for p in model.ae.parameters())
    model.train()
    assert model.net.training and not model.ae.training


def test_decoder_loss_reaches_the_encoder_through_the_frozen_decoder(ae_ckpt):
    batch = _batch()
    model = _module(ae_ckpt, decoder_loss=0.5)
    model.train()
    z_hat = model(batch["points"])
    ce = model.decoder_cross_entropy(z_hat, batch)
    assert ce.ndim == 0 and ce.item() > 0
    # the same number the autoencoder's own loss gives for that z (eq. 3)
    with torch.no_grad():
        cmd_logits, args_out = model.ae.net.decode(z_hat)
        want = model.ae.loss(cmd_logits, args_out, batch["command"], batch["args"])["loss"]
    torch.testing.assert_close(ce.detach(), want, rtol=1e-5, atol=1e-5)
    ce.backward()
    assert all(p.grad is None for p in model.ae.parameters())         # frozen
    grads = [p.grad for p in model.net.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)
    # and the training step adds it to the MSE
    model.zero_grad()
    loss = model.training_step(batch, 0)
    mse = torch.nn.functional.mse_loss(model(batch["points"]), model.target(batch))
    assert loss.item() == pytest.approx(
        mse.item() + 0.5 * model.decoder_cross_entropy(model(batch["points"]), batch).item(),
        rel=1e-4)


def test_validity_term_is_the_decoded_commands_syntax_nll_and_reaches_the_encoder(ae_ckpt):
    from deepcad_lit.models.validity import syntax_nll
    batch = _batch()
    model = _module(ae_ckpt, decoder_loss=0.5, validity_weight=2.0)
    model.train()
    z_hat = model(batch["points"])
    ce, nll = model.decoder_terms(z_hat, batch)
    assert nll.shape == (len(batch["command"]),) and bool((nll >= 0).all())
    with torch.no_grad():                   # -log P(valid) of every row's command logits
        cmd_logits, _ = model.ae.net.decode(z_hat)
    torch.testing.assert_close(nll.detach(), syntax_nll(cmd_logits), rtol=1e-5, atol=1e-5)
    # one pass gives the same cross-entropy as the scored rows alone do
    torch.testing.assert_close(ce.detach(), model.decoder_cross_entropy(z_hat, batch).detach(),
                               rtol=1e-5, atol=1e-5)
    assert model.decoder_terms(z_hat, batch, ce=False)[0] is None
    assert model.decoder_terms(z_hat, batch, validity=False)[1] is None
    nll.mean().backward()
    assert all(p.grad is None for p in model.ae.parameters())         # frozen
    grads = [p.grad for p in model.net.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)
    # the training step adds it to the MSE and the cross-entropy, each at its weight
    model.zero_grad()
    loss = model.training_step(batch, 0)
    z_hat = model(batch["points"])
    mse = torch.nn.functional.mse_loss(z_hat, model.target(batch))
    ce, nll = model.decoder_terms(z_hat, batch)
    assert loss.item() == pytest.approx(mse.item() + 0.5 * ce.item() + 2.0 * nll.mean().item(),
                                        rel=1e-4)
    # and alone, without the cross-entropy
    alone = _module(ae_ckpt, validity_weight=1.0)
    alone.train()
    z_hat = alone(batch["points"])
    want = (torch.nn.functional.mse_loss(z_hat, alone.target(batch))
            + alone.decoder_terms(z_hat, batch, ce=False)[1].mean())
    assert alone.training_step(batch, 0).item() == pytest.approx(want.item(), rel=1e-4)


def test_validation_and_test_score_through_the_decoder(ae_ckpt, tmp_path):
    batch = _batch()
    model = _module(ae_ckpt, acc_every_n_epochs=1)
    trainer = _trainer(tmp_path)
    (val,) = trainer.validate(model, dataloaders=_loader(batch), verbose=False)
    assert val["val/mse"] > 0
    assert 0 <= val["val/acc_cmd"] <= 1
    # an untrained decoder may match no command (then ACC_param has nothing to score)
    assert np.isnan(val["val/acc_param"]) or 0 <= val["val/acc_param"] <= 1
    (test,) = trainer.test(model, dataloaders=_loader(batch), verbose=False)
    assert set(test) == {"test/mse", "test/acc_cmd", "test/acc_param"}
    out = model.predict_step(batch, 0)
    assert out["vectors"].shape == (6, M.MAX_TOTAL_LEN, M.N_COLS) and out["z"].shape == (6, D_Z)


def test_checkpoint_records_the_autoencoder_and_restores_alone(ae_ckpt, tmp_path):
    batch = _batch()
    model = _module(ae_ckpt)
    trainer = _trainer(tmp_path, max_epochs=2, limit_val_batches=0)
    trainer.fit(model, train_dataloaders=_loader(batch))
    path = tmp_path / "pc.ckpt"
    trainer.save_checkpoint(path)
    raw = torch.load(path, map_location="cpu", weights_only=True)      # plain values only
    hp = raw["hyper_parameters"]
    assert hp["ae_ckpt"] == str(ae_ckpt.resolve()) and hp["ae_sha256"] == file_sha256(ae_ckpt)
    assert hp["net_config"]["centres"] == [64, 32, 16] and hp["net_config"]["out_dim"] == D_Z
    assert not any(k.startswith("ae.") for k in raw["state_dict"])    # not copied in
    back = PointCloudEncoderModule.load_from_checkpoint(path).eval()
    model.eval()
    with torch.no_grad():
        torch.testing.assert_close(back(batch["points"]), model(batch["points"]))
        torch.testing.assert_close(back.decode_vectors(back(batch["points"])),
                                   model.decode_vectors(model(batch["points"])))
    # the autoencoder moved: ae_ckpt points at it, the hash still has to match
    moved = tmp_path / "moved.ckpt"
    moved.write_bytes(ae_ckpt.read_bytes())
    again = PointCloudEncoderModule.load_from_checkpoint(path, ae_ckpt=str(moved))
    assert again.hparams["ae_ckpt"] == str(moved.resolve())
    other = tmp_path / "other.ckpt"
    other.write_bytes(ae_ckpt.read_bytes() + b"retrained")
    with pytest.raises(AutoencoderMismatchError, match="not the autoencoder"):
        PointCloudEncoderModule.load_from_checkpoint(path, ae_ckpt=str(other))


def test_the_checkpoint_records_its_clouds_frame_and_an_older_one_is_the_dataset_frame(
        ae_ckpt, tmp_path):
    """cloud_frame=bbox comes back from the checkpoint; a checkpoint of before the option (no
    ``cloud_frame`` among its hyperparameters) loads as the dataset frame it was trained on."""
    model = _module(ae_ckpt, cloud_frame="bbox")
    trainer = _trainer(tmp_path, max_epochs=1, limit_val_batches=0)
    trainer.fit(model, train_dataloaders=_loader(_batch()))
    path = tmp_path / "pc.ckpt"
    trainer.save_checkpoint(path)
    assert torch.load(path, map_location="cpu", weights_only=True)[
        "hyper_parameters"]["cloud_frame"] == "bbox"
    assert PointCloudEncoderModule.load_from_checkpoint(path).cloud_frame == "bbox"
    raw = torch.load(path, map_location="cpu", weights_only=True)
    del raw["hyper_parameters"]["cloud_frame"]
    old = tmp_path / "old.ckpt"
    torch.save(raw, old)
    assert PointCloudEncoderModule.load_from_checkpoint(old).cloud_frame == "dataset"
    with pytest.raises(ValueError, match="cloud_frame='centred'"):
        _module(ae_ckpt, cloud_frame="centred")


def test_bad_configurations_are_refused(ae_ckpt, tmp_path):
    with pytest.raises(ValueError, match="d_z = 16"):
        PointCloudEncoderModule(str(ae_ckpt), net=PointNet2Encoder(out_dim=8, **NET))
    with pytest.raises(ValueError, match="in_features"):
        PointCloudEncoderModule(str(ae_ckpt), net=PointNet2Encoder(out_dim=D_Z, **NET),
                                use_normals=True)
    with pytest.raises(FileNotFoundError, match="ae_ckpt"):
        PointCloudEncoderModule(str(tmp_path / "none.ckpt"), net_config={})
    for key in ("decoder_loss", "validity_weight"):
        with pytest.raises(ValueError, match=f"{key}=-1"):
            PointCloudEncoderModule(str(ae_ckpt), net=PointNet2Encoder(out_dim=D_Z, **NET),
                                    **{key: -1})
    with pytest.raises(ValueError, match="no optimizer"):
        PointCloudEncoderModule(str(ae_ckpt), net=PointNet2Encoder(out_dim=D_Z, **NET)
                                ).configure_optimizers()
