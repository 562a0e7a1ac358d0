"""The DeepCAD release's networks, exactly: its checkpoints in (every figure its own code
computed from them, ``release_weights/``), out (the release's format, bit for bit), and the
``release`` architecture trained here (a real Lightning checkpoint, exported and read back).

Reads ../shared/data/deepcad/release_weights (skips without it; fails under CI=true)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro
from deepcad_lit.lit import CADAutoencoder, LatentGANModule
from deepcad_lit.lit import checkpoints as ck
from deepcad_lit.models.release import (ReleaseCADTransformer, release_config,
                                        state_dict_from_release, state_dict_to_release)

from conftest import _require
from test_train_cli import cli, procedural_root, run_cli  # noqa: F401 (fixture)

AE_TOL, GAN_TOL = 1e-4, 1e-5      # the bounds (the release itself: ~1e-6)


@pytest.fixture(scope="module")
def weights(shared_data) -> Path:
    return _require(shared_data / "deepcad" / "release_weights")


def _equal(a, b, where: str = "") -> None:
    """a and b hold the same keys in the same order and the same tensors bit for bit."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), where
        for k in a:
            _equal(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def test_release_files_load_with_weights_only(weights):
    ae = torch.load(weights / "ckpt_epoch1000.pth", weights_only=True)
    gan = torch.load(weights / "ckpt_epoch200000.pth", weights_only=True)
    keys = json.loads((weights / "state_dict_keys.json").read_text())
    assert {k: list(v.shape) for k, v in ae["model_state_dict"].items()} == keys["ae"]
    assert {k: list(v.shape) for k, v in gan["netG_state_dict"].items()} == keys["generator"]
    assert {k: list(v.shape) for k, v in gan["netD_state_dict"].items()} == keys["critic"]
    assert ck.kind_of(ae) == "release_autoencoder" and ck.kind_of(gan) == "release_gan"


def test_autoencoder_gives_the_release_outputs(weights):
    """encode, decode and the argmax of the release's own code, on 6 real models."""
    model = CADAutoencoder.from_release(weights / "ckpt_epoch1000.pth")
    assert not model.training and next(model.parameters()).dtype == torch.float32
    assert model.net.config["arch"] == "release"
    with h5py.File(weights / "ae_io.h5") as f:
        io = {k: f[k][:] for k in f}
    vec = torch.from_numpy(io["vec"])
    command, args = vec[..., 0], vec[..., 1:]
    with torch.no_grad():
        z = model.encode(command, args)
        cmd_logits, args_logits = model.net.decode(z)
        out = model.reconstruct(command, args)
    assert z.shape == (6, 256) and cmd_logits.shape == (6, 60, 6)
    assert args_logits.shape == (6, 60, 16, 257) and out.shape == (6, 60, 17)
    diffs = {"z": (z - torch.from_numpy(io["z"])).abs().max().item(),
             "command_logits": (cmd_logits - torch.from_numpy(io["command_logits"]))
             .abs().max().item(),
             "args_logits": (args_logits - torch.from_numpy(io["args_logits"])).abs().max().item()}
    print("max |ours - release|:", diffs)
    assert all(d <= AE_TOL for d in diffs.values()), diffs
    np.testing.assert_array_equal(out.numpy(), io["out_vec"])


def test_gan_gives_the_release_outputs(weights):
    gan = LatentGANModule.from_release(weights / "ckpt_epoch200000.pth")
    ae = CADAutoencoder.from_release(weights / "ckpt_epoch1000.pth")
    assert not gan.training
    with h5py.File(weights / "lgan_io.h5") as f:
        io = {k: f[k][:] for k in f}
    with torch.no_grad():
        fake = gan(torch.from_numpy(io["noise"]))
        scores = gan.critic(fake)
        cmd_logits, _ = ae.net.decode(fake)
    assert fake.shape == (16, 256) and scores.shape == (16,)
    diffs = {"fake_z": (fake - torch.from_numpy(io["fake_z"])).abs().max().item(),
             "critic": (scores - torch.from_numpy(io["critic"])).abs().max().item(),
             "command_logits": (cmd_logits - torch.from_numpy(io["command_logits"]))
             .abs().max().item()}
    print("max |ours - release|:", diffs)
    assert all(d <= GAN_TOL for d in diffs.values()), diffs
    # three hidden layers, LeakyReLU 0.01, a tanh output (format.md section 8)
    assert gan.hparams.generator_config == {"d_noise": 64, "d_z": 256, "d_hidden": 512,
                                            "n_hidden": 3, "slope": 0.01, "tanh": True}
    assert fake.abs().max() < 1


def test_state_dict_names_both_ways(weights):
    state = torch.load(weights / "ckpt_epoch1000.pth", weights_only=True)["model_state_dict"]
    net = ReleaseCADTransformer(**release_config(state))
    net.load_state_dict(state_dict_from_release(state))          # strict: every name maps
    _equal(state_dict_to_release(net.state_dict()), dict(state))
    with pytest.raises(ValueError, match="not keys of the release"):
        state_dict_from_release({**state, "encoder.extra.weight": torch.zeros(1)})


def test_import_then_export_is_bit_for_bit(weights, tmp_path):
    """Through the CLI, fresh processes: import_release -> export_release gives the release's
    files back, every tensor and value the same."""
    cli(["task=import_release", f"ae={weights / 'ckpt_epoch1000.pth'}",
         f"lgan={weights / 'ckpt_epoch200000.pth'}", f"out={tmp_path / 'imported'}",
         f"hydra.run.dir={tmp_path / 'run'}"])
    imported = tmp_path / "imported"
    gan_ckpt = torch.load(imported / "lgan.ckpt", weights_only=True)
    assert gan_ckpt["hyper_parameters"]["ae_ckpt"] == str((imported / "autoencoder.ckpt")
                                                          .resolve())
    from deepcad_lit.lit.frozen import file_sha256
    assert gan_ckpt["hyper_parameters"]["ae_sha256"] == file_sha256(imported /
                                                                    "autoencoder.ckpt")
    # ordinary checkpoints: Lightning's loader reads them
    CADAutoencoder.load_from_checkpoint(imported / "autoencoder.ckpt", weights_only=True)
    LatentGANModule.load_from_checkpoint(imported / "lgan.ckpt", weights_only=True)
    for ckpt, name in (("autoencoder.ckpt", "ckpt_epoch1000.pth"),
                       ("lgan.ckpt", "ckpt_epoch200000.pth")):
        cli(["task=export_release", f"ckpt={imported / ckpt}", f"out={tmp_path / name}",
             f"hydra.run.dir={tmp_path / 'run'}"])
        _equal(torch.load(tmp_path / name, weights_only=True),
               torch.load(weights / name, weights_only=True), name)


def _tiny_release_run(data_root: Path, out: Path, steps: int = 6) -> list[str]:
    return ["task=train", "data=deepcad", f"data.root={data_root}", "data.batch_size=4",
            "data.num_workers=0", "+experiment=ours", "model=autoencoder_release",
            "model.net.d_model=32", "model.net.n_heads=8", "model.net.dim_ff=64",
            "model.net.n_layers_enc=2", "model.net.n_layers_dec=2", "model.net.d_z=32",
            "model.net.arg_embed_dim=8", "model.scheduler.total_iters=2",
            f"+trainer.max_steps={steps}", "trainer.max_epochs=100", "logger=csv",
            "test=false", f"hydra.run.dir={out}"]


@pytest.mark.slow
def test_trained_release_architecture_exports_and_reads_back(procedural_root, tmp_path):
    """`+experiment=ours model=autoencoder_release` trains real steps and writes a checkpoint;
    export_release (a fresh process) writes the release's format, with the Adam moments in
    the release's parameter order; from_release reads it back to the same outputs."""
    run = tmp_path / "train"
    cli(_tiny_release_run(procedural_root, run))
    ckpt = run / "checkpoints" / "last.ckpt"
    state = torch.load(ckpt, weights_only=True)
    assert state["global_step"] == 6
    assert state["hyper_parameters"]["net_config"]["arch"] == "release"
    cli(["task=export_release", f"ckpt={ckpt}", f"out={tmp_path / 'out'}",
         f"hydra.run.dir={tmp_path / 'run'}"])
    exported = torch.load(tmp_path / "out" / "ckpt_epoch1000.pth", weights_only=True)
    assert set(exported) == {"clock", "model_state_dict", "optimizer_state_dict",
                             "scheduler_state_dict"}
    assert exported["clock"]["step"] == 6
    # the moments: release parameter i is our parameter order[i]
    release_params = [k for k in exported["model_state_dict"] if not k.endswith(".position")]
    ours = CADAutoencoder.load_from_checkpoint(ckpt, weights_only=True).eval()
    names = [n for n, _ in ours.named_parameters()]
    ours_state = state["optimizer_states"][0]["state"]
    for i, name in enumerate(release_params):
        theirs = exported["optimizer_state_dict"]["state"][i]
        j = names.index("net." + state_dict_from_release({name: None}).popitem()[0])
        assert torch.equal(theirs["exp_avg"], ours_state[j]["exp_avg"]), name
    back = CADAutoencoder.from_release(tmp_path / "out" / "ckpt_epoch1000.pth")
    vec = torch.from_numpy(macro.pad_vector(np.array(
        [[macro.SOL_IDX] + [-1] * 16, [macro.CIRCLE_IDX, 128, 160] + [-1] * 2 + [32] + [-1] * 11,
         [macro.EXT_IDX] + [-1] * 5 + [128, 128, 128, 128, 128, 128, 64, 160, 128, 0, 0],
         [macro.EOS_IDX] + [-1] * 16]))[None])
    with torch.no_grad():
        for a, b in zip(ours.net(vec[..., 0], vec[..., 1:]), back.net(vec[..., 0], vec[..., 1:])):
            assert torch.equal(a, b)


def test_reconstruct_and_generate_take_release_files(weights, tmp_path):
    """task=reconstruct ckpt=<release .pth> on the six models of ae_io.h5 (a data root of
    vector files) writes the release's out_vec; task=generate with the release's GAN and
    autoencoder writes models; without the autoencoder it asks for one."""
    with h5py.File(weights / "ae_io.h5") as f:
        ids = [i.decode() for i in f["ids"][:]]
        vec, out_vec = f["vec"][:], f["out_vec"][:]
    root = tmp_path / "data"                   # the release's layout: cad_vec/XXXX/ID.h5
    ids = [f"{mid[:4]}/{mid}" for mid in ids]
    for mid, v in zip(ids, vec):
        n = int(np.argmax(v[:, 0] == macro.EOS_IDX)) + 1
        (root / "cad_vec" / mid).parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(root / "cad_vec" / f"{mid}.h5", "w") as f:
            f.create_dataset("vec", data=v[:n])
    (root / "train_val_test_split.json").write_text(
        json.dumps({"train": [], "validation": [], "test": ids}))
    out = tmp_path / "predictions"
    cli(["task=reconstruct", f"ckpt={weights / 'ckpt_epoch1000.pth'}", "data=deepcad",
         f"data.root={root}", "data.num_workers=0", f"out={out}",
         f"hydra.run.dir={tmp_path / 'run'}"])
    for mid, expected in zip(ids, out_vec):
        with h5py.File(out / f"{mid.replace('/', '_')}.h5") as f:
            np.testing.assert_array_equal(f["out_vec"][:], expected, err_msg=mid)

    gen = tmp_path / "generated"
    cli(["task=generate", f"ckpt={weights / 'ckpt_epoch200000.pth'}",
         f"ae={weights / 'ckpt_epoch1000.pth'}", "n=4", f"out={gen}", "workers=1",
         f"hydra.run.dir={tmp_path / 'run'}"])
    report = json.loads((gen / "report.json").read_text())
    assert len(list((gen / "models").glob("*.h5"))) + len(list(gen.rglob("rejected/*.h5"))) \
        >= 4, report
    proc = run_cli(["task=generate", f"ckpt={weights / 'ckpt_epoch200000.pth'}", "n=4",
                    f"out={tmp_path / 'g2'}", f"hydra.run.dir={tmp_path / 'run'}"],
                   debug=False)
    assert proc.returncode == 2
    assert "does not name the autoencoder" in proc.stderr and "fix: ae_ckpt=PATH" in \
        proc.stderr, proc.stderr


@pytest.mark.slow
def test_release_file_as_training_start(weights, procedural_root, tmp_path):
    """ckpt_path=<the release .pth> starts training from its weights (step 0) with the
    release's architecture; with the paper's network the run is refused, naming the fix."""
    proc = run_cli(["task=train", "data=deepcad", f"data.root={procedural_root}",
                    "data.num_workers=0", "model=autoencoder",
                    f"ckpt_path={weights / 'ckpt_epoch1000.pth'}",
                    f"hydra.run.dir={tmp_path / 'paper'}"], debug=False, timeout=300)
    assert proc.returncode == 2 and "model=autoencoder_release" in proc.stderr, proc.stderr
    run = tmp_path / "release"
    cli(["task=train", "data=deepcad", f"data.root={procedural_root}", "data.batch_size=4",
         "data.num_workers=0", "model=autoencoder_release", "+trainer.max_steps=1",
         "trainer.max_epochs=1", "model.optimizer.lr=0", "model.scheduler=null",
         "logger=none", "test=false", f"ckpt_path={weights / 'ckpt_epoch1000.pth'}",
         f"hydra.run.dir={run}"])
    state = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    release = torch.load(weights / "ckpt_epoch1000.pth", weights_only=True)
    ours = {k[len("net."):]: v for k, v in state["state_dict"].items() if k.startswith("net.")}
    # lr 0: one step leaves the weights as the release file has them
    _equal(state_dict_to_release(ours), dict(release["model_state_dict"]))
    assert state["global_step"] == 1


@pytest.mark.slow
def test_export_of_another_architecture_names_the_one_it_needs(procedural_root, tmp_path):
    run = tmp_path / "paper"
    cli(["task=train", "data=deepcad", f"data.root={procedural_root}", "data.batch_size=4",
         "data.num_workers=0", "model=autoencoder_tiny", "+trainer.max_steps=1",
         "trainer.max_epochs=1", "logger=none", "test=false", f"hydra.run.dir={run}"])
    proc = run_cli(["task=export_release", f"ckpt={run / 'checkpoints' / 'last.ckpt'}",
                    f"out={tmp_path / 'x.pth'}", f"hydra.run.dir={tmp_path / 'run'}"],
                   debug=False)
    assert proc.returncode == 2
    assert "of the 'paper' architecture" in proc.stderr
    assert "model=autoencoder_release" in proc.stderr
    assert not (tmp_path / "x.pth").exists()


def test_a_regression_network_of_the_release_architecture_does_not_export(tmp_path):
    """Alt-Regr on the release's network (Table 2's methods share it) has a regression head
    the release never had: export_release refuses it, saying why, and writes nothing."""
    net = ReleaseCADTransformer.from_representation("regr", d_model=32, n_heads=8, dim_ff=64,
                                                    n_layers_enc=1, n_layers_dec=1, d_z=32,
                                                    arg_embed_dim=8)
    path = tmp_path / "regr.ckpt"
    torch.save({"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
                "hyper_parameters": {"net_config": net.config}}, path)
    with pytest.raises(ck.CheckpointError, match="regression network"):
        ck.export_release_autoencoder(path, tmp_path / "out.pth")
    assert not (tmp_path / "out.pth").exists()
