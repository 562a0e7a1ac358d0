"""The LightningModule: it overfits real models (the CI acceptance), scores every
representation on release vectors, and rebuilds itself from a checkpoint."""

from __future__ import annotations

import json
import time
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate

from deepcad_lit.cad import CADError, load_json, macro
from deepcad_lit.data.convert import pack_vectors
from deepcad_lit.data.datamodule import CADDataModule
from deepcad_lit.lit import CADAutoencoder

CONF = Path(__file__).resolve().parents[1] / "conf"


def write_real_dataset(json_dir, root, n: int) -> list[str]:
    """The first ``n`` models of ``json_dir`` within the limits, packed into ``root`` with a
    split whose train, validation and test are all of them."""
    ids, vecs = [], []
    for path in sorted(json_dir.glob("*.json")):
        try:
            vecs.append(load_json(path).to_vector())
        except (CADError, ValueError):
            continue
        ids.append(f"{json_dir.name}/{path.stem}")
        if len(ids) == n:
            break
    root.mkdir(parents=True, exist_ok=True)
    pack_vectors(root / "vectors.h5", ids, vecs)
    (root / "train_val_test_split.json").write_text(
        json.dumps({"train": ids, "validation": ids, "test": ids}))
    return ids


@pytest.fixture(scope="module")
def real64(deepcad_json_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("real64")
    write_real_dataset(deepcad_json_dir, root, 64)
    return root


def make_module(representation: str = "ours", *overrides: str, seed: int = 0) -> CADAutoencoder:
    """The LightningModule of conf/model/autoencoder_tiny.yaml (Hydra-instantiated)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=["task=train", "model=autoencoder_tiny",
                                           f"data.representation={representation}",
                                           *overrides])
    torch.manual_seed(seed)
    return instantiate(cfg.model)


def make_trainer(tmp_path, **kwargs) -> L.Trainer:
    opts = dict(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                enable_progress_bar=False, enable_model_summary=False, gradient_clip_val=1.0,
                default_root_dir=tmp_path)
    return L.Trainer(**{**opts, **kwargs})


def test_overfits_64_real_models(real64, tmp_path):
    """The CI acceptance: a small configuration overfits 64 real models to ACC_cmd >= 99%
    and ACC_param >= 95% on those same models (one batch of 64, 200 steps)."""
    L.seed_everything(0)
    dm = CADDataModule(root=str(real64), batch_size=64, num_workers=0, seed=0)
    model = make_module()
    trainer = make_trainer(tmp_path, max_epochs=200, check_val_every_n_epoch=1000,
                           num_sanity_val_steps=0)
    t0 = time.perf_counter()
    trainer.fit(model, datamodule=dm)
    seconds = time.perf_counter() - t0
    train_loss = float(trainer.callback_metrics["train/loss"])        # the last epoch's
    (result,) = trainer.validate(model, datamodule=dm, verbose=False)
    print(f"overfit 64 models: {trainer.global_step} steps in {seconds:.0f}s, "
          f"train loss {train_loss:.4f}; {result}")
    assert trainer.global_step == 200
    assert result["val/acc_cmd"] >= 0.99
    assert result["val/acc_param"] >= 0.95
    assert train_loss < 0.5


def _release_batch(vectors: list[np.ndarray]) -> torch.Tensor:
    return torch.from_numpy(np.stack([macro.pad_vector(v) for v in vectors]))


@pytest.mark.parametrize("representation", ["ours", "rel", "trans", "arcmid", "regr"])
def test_every_representation_is_scored_on_release_vectors(real64, representation, tmp_path):
    """Validation decodes the network's arrays back to release vectors: an untrained network
    of each representation gives scores in [0, 1], and the ground truth decoded from the
    batch is the release vector (exactly, for the lossless representations)."""
    dm = CADDataModule(root=str(real64), batch_size=16, num_workers=0,
                       representation=representation, max_val=16)
    model = make_module(representation)
    (result,) = make_trainer(tmp_path).validate(model, datamodule=dm, verbose=False)
    assert 0 <= result["val/acc_cmd"] <= 1
    assert np.isnan(result["val/acc_param"]) or 0 <= result["val/acc_param"] <= 1
    dm.setup("validate")
    batch = next(iter(dm.val_dataloader()))
    gt = model._release_gt(batch)
    assert gt.shape == (len(batch["id"]), 60, macro.N_COLS)
    release = _release_batch([dm.store.get(i) for i in batch["id"]])
    if representation != "arcmid":          # arcmid is lossy by design (data.variants)
        assert torch.equal(gt, release)
    assert torch.equal(gt[..., 0], release[..., 0])


def test_perfect_prediction_scores_one(real64):
    """The scoring path itself: the ground truth pushed through the representation's decode
    as a prediction scores ACC 100%."""
    dm = CADDataModule(root=str(real64), batch_size=32, num_workers=0, representation="rel")
    dm.setup("validate")
    batch = next(iter(dm.val_dataloader()))
    model = make_module("rel")
    pred = model._to_release(batch["command"], batch["args"])
    model.val_acc_cmd.update(pred, model._release_gt(batch))
    model.val_acc_param.update(pred, model._release_gt(batch))
    assert model.val_acc_cmd.compute() == 1 and model.val_acc_param.compute() == 1


def test_checkpoint_rebuilds_the_network(real64, tmp_path):
    dm = CADDataModule(root=str(real64), batch_size=32, num_workers=0)
    model = make_module()
    trainer = make_trainer(tmp_path, max_steps=2, limit_val_batches=0)
    trainer.fit(model, datamodule=dm)
    path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(path)
    loaded = CADAutoencoder.load_from_checkpoint(path, map_location="cpu")   # no net given
    assert loaded.net.config == model.net.config
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()))
    model.eval(), loaded.eval()
    with torch.no_grad():
        torch.testing.assert_close(loaded.encode(batch["command"], batch["args"]),
                                   model.encode(batch["command"], batch["args"]))
    out = loaded.predict_step(batch, 0)
    assert out["id"] == batch["id"]
    assert out["vectors"].shape == (len(batch["id"]), 60, macro.N_COLS)
    assert torch.equal(out["vectors"], loaded.reconstruct(batch["command"], batch["args"]))


def test_optimizer_schedule_is_a_linear_warmup():
    model = make_module("ours", "model.optimizer.lr=1e-3", "model.scheduler.total_iters=10",
                        "model.scheduler.start_factor=0.05")
    conf = model.configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    assert conf["lr_scheduler"]["interval"] == "step"
    lrs = []
    for _ in range(15):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step(), sched.step()
    assert lrs[0] == pytest.approx(5e-5)
    assert all(b > a for a, b in zip(lrs[:10], lrs[1:11]))
    assert lrs[10:] == [pytest.approx(1e-3)] * 5


def test_network_must_fit_the_representation():
    net = make_module("ours").net                        # 16 parameters
    with pytest.raises(ValueError, match="trans"):
        CADAutoencoder(net, representation="trans")
    with pytest.raises(ValueError, match="regr"):
        CADAutoencoder(net, representation="regr")


def test_bf16_mixed_trains_with_clipping_and_a_fused_optimizer(real64, tmp_path):
    """trainer.precision=auto picks bf16-mixed on CPUs with AMX: Lightning alone refuses to
    clip gradients for the fused Adam there; the module clips them itself (to the norm)."""
    L.seed_everything(0)
    dm = CADDataModule(root=str(real64), batch_size=16, num_workers=0, seed=0)
    model = make_module()
    norms = []

    class Record(L.Callback):
        def on_before_optimizer_step(self, trainer, pl_module, optimizer):
            grads = [p.grad for p in pl_module.parameters() if p.grad is not None]
            norms.append(float(torch.linalg.vector_norm(torch.stack(
                [torch.linalg.vector_norm(g) for g in grads]))))

    trainer = make_trainer(tmp_path, precision="bf16-mixed", max_steps=3,
                           gradient_clip_val=1e-3, num_sanity_val_steps=0,
                           limit_val_batches=0, callbacks=[Record()])
    trainer.fit(model, datamodule=dm)
    assert trainer.global_step == 3
    # on_before_optimizer_step runs before the clipping: the raw norms exceed the limit;
    # the gradients left after the last step are the clipped ones
    assert norms and all(n > 1e-3 for n in norms)
    grads = [q.grad for q in model.parameters() if q.grad is not None]
    total = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g)
                                                        for g in grads])))
    assert total <= 1e-3 * 1.01
