"""Every task that takes a checkpoint says what it was given and what it needs, for each kind
of file: an autoencoder, a latent GAN, a PointNet++ encoder, the release's two .pth files, a
file that is no checkpoint, one cut short, a pickle of objects, a torch file of another
program (``deepcad_lit.lit.checkpoints``), in-process for every option and through the CLI.

The project's checkpoints are made here (tiny untrained networks, saved as a trainer saves
them); the release's files come from ../shared/data/deepcad/release_weights (their cases skip
without it; fail under CI=true)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from deepcad_lit.lit import checkpoints as ck

from conftest import _require
from test_cli_errors import user_error


def _save(module, path: Path) -> Path:
    import lightning as L
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(module)
    trainer.save_checkpoint(path, weights_only=False)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory, shared_data) -> dict[str, Path]:
    """One file of each kind (the release's only where ../shared has them)."""
    from deepcad_lit.lit import CADAutoencoder, LatentGANModule, PointCloudEncoderModule
    from deepcad_lit.models import CADTransformer, LatentCritic, LatentGenerator
    from deepcad_lit.models.pointnet2 import PointNet2Encoder

    d = tmp_path_factory.mktemp("kinds")
    torch.manual_seed(0)
    ae = _save(CADAutoencoder(CADTransformer(d_model=32, n_heads=2, n_layers_enc=1,
                                             n_layers_dec=1, dim_ff=32, d_z=16,
                                             arg_embed_dim=8)), d / "ae.ckpt")
    gan = _save(LatentGANModule(LatentGenerator(d_noise=8, d_z=16, d_hidden=16, n_hidden=1),
                                LatentCritic(d_z=16, d_hidden=16, n_hidden=1)), d / "gan.ckpt")
    net = PointNet2Encoder(out_dim=16, centres=(16, 8), radii=(0.2, 0.4), k=4,
                           mlps=((8,), (8,), (16,)), head=(16,))
    pc = _save(PointCloudEncoderModule(str(ae), net=net), d / "pc2cad.ckpt")
    text = d / "notes.ckpt"
    text.write_text("my notes, not a checkpoint\n")
    cut = d / "cut.ckpt"
    cut.write_bytes(ae.read_bytes()[: ae.stat().st_size // 2])
    pickle = d / "module.pt"
    torch.save({"model": torch.nn.Linear(2, 2)}, pickle)
    other = d / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    points = d / "scan.npy"
    np.save(points, np.random.default_rng(0).uniform(-1, 1, (2048, 3)).astype(np.float32))
    out = {"points": points, "autoencoder": ae, "latent_gan": gan, "pc2cad": pc, "text": text, "cut": cut,
           "pickle": pickle, "other": other}
    weights = shared_data / "deepcad" / "release_weights"
    if (weights / "ckpt_epoch1000.pth").is_file():
        out["release_autoencoder"] = weights / "ckpt_epoch1000.pth"
        out["release_gan"] = weights / "ckpt_epoch200000.pth"
    return out


SAYS = {"text": "is not a checkpoint (not a file torch writes",
        "cut": "is a torch file cut short",
        "pickle": "holds objects other than tensors and plain values (torch.nn.modules.linear",
        "other": "is a torch file but not a checkpoint of this project nor of the DeepCAD"}


def _file(files, kind) -> Path:
    if kind not in files:
        _require(Path("../shared/data/deepcad/release_weights/ckpt_epoch1000.pth"))
    return files[kind]


@pytest.mark.parametrize("kind", list(ck.KINDS))
def test_each_kind_is_recognised(files, kind):
    assert ck.read_checkpoint(_file(files, kind)).kind == kind


@pytest.mark.parametrize("kind", list(SAYS))
def test_files_that_are_no_checkpoint_say_what_they_are(files, kind):
    with pytest.raises(ck.CheckpointError) as e:
        ck.read_checkpoint(files[kind], "ae_ckpt")
    assert str(e.value.message).startswith(f"ae_ckpt={files[kind]} ")
    assert SAYS[kind] in e.value.message
    with pytest.raises(ck.CheckpointError, match="no such file"):
        ck.read_checkpoint(files[kind].with_name("missing.ckpt"))


# what each option of each task takes
OPTIONS = [("reconstruct", "ckpt", ck.AUTOENCODERS), ("train_lgan", "ae_ckpt", ck.AUTOENCODERS),
           ("generate", "ckpt", ck.GANS), ("pc2cad", "ckpt", ("pc2cad",)),
           ("export_release", "ckpt", ("autoencoder", "latent_gan"))]


@pytest.mark.parametrize("task,option,takes", OPTIONS)
@pytest.mark.parametrize("kind", list(ck.KINDS))
def test_an_option_names_what_it_was_given_and_what_it_needs(files, task, option, takes, kind):
    path = _file(files, kind)
    if kind in takes:
        assert ck.expect(path, takes, option, task).kind == kind
        return
    with pytest.raises(ck.CheckpointError) as e:
        ck.expect(path, takes, option, task)
    assert e.value.message.startswith(f"{option}={path} is {ck.KINDS[kind]}; "
                                      f"{option} of task={task} needs ")
    assert e.value.fix.startswith(f"{option}=PATH of ")


@pytest.mark.slow
@pytest.mark.parametrize("args,kind,says", [
    (["task=train_lgan", "ae_ckpt={latent_gan}"], "latent_gan",
     "is a latent GAN checkpoint (task=train_lgan); ae_ckpt of task=train_lgan needs an "
     "autoencoder checkpoint"),
    (["task=generate", "ckpt={autoencoder}"], "autoencoder",
     "is an autoencoder checkpoint (task=train); ckpt of task=generate needs a latent GAN"),
    (["task=reconstruct", "ckpt={pc2cad}"], "pc2cad",
     "is a PointNet++ point-cloud encoder checkpoint (task=train_pc2cad); ckpt of "
     "task=reconstruct needs an autoencoder"),
    (["task=interpolate", "ckpt={release_gan}", "a=x", "b=y"], "release_gan",
     "is the DeepCAD release's latent GAN"),
    (["task=train_pc2cad", "ae_ckpt={release_gan}"], "release_gan",
     "ae_ckpt needs an autoencoder"),
    (["task=pc2cad", "ckpt={release_autoencoder}", "input={points}"], "release_autoencoder",
     "is the DeepCAD release's autoencoder"),
    (["task=encode", "ckpt={cut}"], "cut", "is a torch file cut short"),
    (["task=generate", "ckpt={text}"], "text", "is not a checkpoint"),
])
def test_through_the_cli(files, args, kind, says, tmp_path):
    _file(files, kind)
    error, fix = user_error([a.format(**files) for a in args] +
                            ["data=procedural", f"hydra.run.dir={tmp_path / 'run'}"])
    assert says in error, error
    assert str(files[kind]) in error
    assert "=PATH of " in fix
