"""``task=train_lgan latents=train+pool``: the latent GAN learns from the train split's latents
plus those of the first models of the data's stream pool. A toy training on
the project's own procedural data with a pool of 40 models, one of them planted as a
validation model: the data module holds train + K latents, the planted model is left out, the
pool's cache is encoded once and reused (and re-encoded for another pool), on real data the
pool is the mix's, the options' errors name their key, and the main job passes its
``gan_latents`` through.

Data: 24 models of the project's generator (checked, as data=procedural makes them), the
stream's pool made here (vectors only), an untrained tiny autoencoder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from deepcad_lit.cad import UsageError
from deepcad_lit.data import stream as S
from deepcad_lit.data.convert import pack_vectors
from deepcad_lit.data.latents import LatentDataModule, Latents, read_latents, write_latents
from deepcad_lit.data.store import PACKED_NAME, PackedStore
from deepcad_lit.runs import latents as E
from deepcad_lit.tasks import main, train_lgan

from test_gan_budget import benchmark_module
from test_train_cli import compose_run, make_procedural
from conftest import tiny_autoencoder_ckpt

N_FIXED, N_POOL, K = 24, 40, 8
TWIN = "9999/twin0003"          # a validation model whose vector is pool model 3's


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    """A procedural data folder, its stream folder (a pool of 40), and a validation model
    that is pool model 3."""
    base = tmp_path_factory.mktemp("lgan_pool")
    root = make_procedural(base / "proc", N_FIXED)
    folder = base / "stream"
    pool = PackedStore(S.ensure_pool(folder, N_POOL, seed=0, checked=False, workers=1))
    store = PackedStore(root / PACKED_NAME)
    split = json.loads((root / "train_val_test_split.json").read_text())
    split["validation"].append(TWIN)
    pack_vectors(root / PACKED_NAME, [*store.ids, TWIN],
                 [store.get(i) for i in store.ids] + [pool.get(pool.ids[3])])
    (root / "train_val_test_split.json").write_text(json.dumps(split))
    return {"root": root, "folder": folder, "pool_ids": list(pool.ids),
            "train": split["train"]}


@pytest.fixture(scope="module")
def ae_ckpt(tmp_path_factory) -> Path:
    """An untrained tiny autoencoder (d_z 16), as a trainer writes it."""
    return tiny_autoencoder_ckpt(tmp_path_factory.mktemp("ae") / "tiny.ckpt")


def _data(data: dict) -> list[str]:
    return ["data=procedural", f"data.root={data['root']}", f"data.generate.n={N_FIXED}",
            "data.generate.workers=1", f"data.stream.pool={N_POOL}",
            f"data.stream.folder={data['folder']}", "data.stream.workers=1",
            "data.batch_size=8", "data.num_workers=0"]


TINY_GAN = ["model.iterations=2", "model.n_critic=1", "model.generator.d_noise=8",
            "model.generator.d_hidden=16", "model.generator.n_hidden=1",
            "model.critic.d_hidden=16", "model.critic.n_hidden=1", "lgan_batch_size=8",
            "logger=none", "callbacks=none", "+trainer.enable_progress_bar=false",
            "+progress=false", "threads=torch"]


@pytest.fixture
def counted(monkeypatch) -> dict[str, int]:
    """Calls of the two encoders, and the LatentDataModule each training built."""
    calls = {"split": 0, "pool": 0, "modules": []}
    split, pool = E.encode_split, E.encode_pool

    def encode_split(*a, **k):
        calls["split"] += 1
        return split(*a, **k)

    def encode_pool(*a, **k):
        calls["pool"] += 1
        return pool(*a, **k)

    class Recorded(LatentDataModule):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            calls["modules"].append(self)

    monkeypatch.setattr(E, "encode_split", encode_split)
    monkeypatch.setattr(E, "encode_pool", encode_pool)
    monkeypatch.setattr(train_lgan, "LatentDataModule", Recorded)
    return calls


def _train(data, ae_ckpt, run: Path, *overrides: str) -> dict:
    cfg = compose_run(["task=train_lgan", f"ae_ckpt={ae_ckpt}", *_data(data), *TINY_GAN,
                       *overrides], run)
    return train_lgan.run(cfg)


def test_train_plus_pool_trains_on_train_and_k_pool_latents_encoded_once(
        data, ae_ckpt, counted, tmp_path):
    result = _train(data, ae_ckpt, tmp_path / "one", "latents=train+pool", f"latents_pool={K}")
    n_train = len(data["train"])
    assert result["iterations"] >= 2 and Path(result["checkpoint"]).is_file()
    assert result["latents_from"] == {"train": n_train, "pool": K}
    assert result["n_latents"] == n_train + K
    pool_file = ae_ckpt.with_name(f"{ae_ckpt.stem}.latents.pool{K}.h5")
    assert result["pool_latents"] == str(pool_file)
    assert result["latents"] == str(ae_ckpt.with_name(f"{ae_ckpt.stem}.latents.train.h5"))
    # what the GAN's data module held: the train split's latents, then the pool's first K
    # models less pool model 3 (a validation model's vector), as the stream leaves it out
    dm = counted["modules"][0]
    kept = [i for i in data["pool_ids"] if i != data["pool_ids"][3]][:K]
    assert sorted(dm.latents.ids[:n_train]) == sorted(data["train"])
    assert dm.latents.ids[n_train:] == kept and data["pool_ids"][3] not in dm.latents.ids
    assert len(dm.train_dataloader().dataset) == n_train + K
    assert dm.latents.z.shape == (n_train + K, 16)
    cached = read_latents(pool_file)
    assert cached.split == f"pool{K}" and cached.ids == kept
    assert cached.source == S.pool_identity(S.pool_path(data["folder"], N_POOL))
    assert (counted["split"], counted["pool"]) == (1, 1)

    # a second run reads both caches: nothing encoded again, the pool's file untouched
    mtime = pool_file.stat().st_mtime_ns
    again = _train(data, ae_ckpt, tmp_path / "two", "latents=train+pool", f"latents_pool={K}")
    assert (counted["split"], counted["pool"]) == (1, 1)
    assert pool_file.stat().st_mtime_ns == mtime
    assert again["latents_from"] == {"train": n_train, "pool": K}
    assert counted["modules"][1].latents.ids == dm.latents.ids


def test_the_validity_term_trains_through_the_task_with_the_autoencoders_decoder(
        data, ae_ckpt, tmp_path):
    """model.validity_weight > 0: task=train_lgan loads the frozen autoencoder for the term,
    the generator's steps report the decoded samples' P(valid), and the GAN's checkpoint
    holds the GAN alone."""
    result = _train(data, ae_ckpt, tmp_path / "v", "model.validity_weight=1.0")
    assert result["iterations"] >= 2
    assert 0.0 <= result["metrics"]["train/syntax_valid"] <= 1.0
    state = torch.load(result["checkpoint"], map_location="cpu", weights_only=False)
    assert state["hyper_parameters"]["validity_weight"] == 1.0
    assert {k.split(".")[0] for k in state["state_dict"]} == {
        "generator", "critic", "iterations_done", "critic_steps"}


def test_the_pool_alone_and_a_stale_pool_cache(data, ae_ckpt, counted, tmp_path):
    """latents=pool: the pool's latents only; a cache of another pool (its identity) or of
    another autoencoder is encoded again, not read."""
    from hydra.utils import instantiate

    cfg = compose_run(["task=train_lgan", f"ae_ckpt={ae_ckpt}", *_data(data)], tmp_path / "r")
    dm = instantiate(cfg.data)
    n = 5
    path, ref = E.ensure_pool_latents(ae_ckpt, dm, n, progress=False)
    assert counted["pool"] == 1
    latents = LatentDataModule(dm, None, ref.sha256, pool_path=path, pool_n=n)
    assert latents.d_z == 16 and latents.counts == {"pool": n}
    assert latents.latents.ids == data["pool_ids"][:3] + data["pool_ids"][4:n + 1]

    E.ensure_pool_latents(ae_ckpt, dm, n, progress=False)
    assert counted["pool"] == 1                                       # read
    old = read_latents(path)
    for stale in (Latents(old.ids, old.z, old.ae_sha256, old.split, old.representation,
                          "another pool"),
                  Latents(old.ids, old.z, "0" * 64, old.split, old.representation,
                          old.source)):
        write_latents(path, stale)
        E.ensure_pool_latents(ae_ckpt, dm, n, progress=False)
        assert read_latents(path).source == old.source
        assert read_latents(path).ae_sha256 == ref.sha256
    assert counted["pool"] == 3

    # more than the pool holds (39 once the validation model's twin is left out)
    with pytest.raises(UsageError) as e:
        E.ensure_pool_latents(ae_ckpt, dm, 1000, progress=False)
    assert e.value.message.startswith("latents_pool=1000 asks for more models than the pool")
    assert f"{N_POOL - 1} once its validation and test vectors are left out" in e.value.message
    assert e.value.fix.startswith(f"latents_pool={N_POOL - 1} or less")


def test_on_real_data_the_pool_is_the_mixs(data, ae_ckpt, tmp_path):
    """data.mix (a real-layout folder; here the same vectors): the mix's pool, its
    validation and test vectors left out by the mix's own code; without data.mix, none."""
    from deepcad_lit.data.datamodule import CADDataModule

    mix = {"share": 0.5, "pool": N_POOL, "folder": str(data["folder"]), "workers": 1}
    dm = CADDataModule(root=str(data["root"]), batch_size=8, mix=mix)
    assert dm.training_pool_path == S.pool_path(data["folder"], N_POOL)
    pool = dm.training_pool(K)
    assert pool.ids == [i for i in data["pool_ids"] if i != data["pool_ids"][3]][:K]
    assert pool.augmenter is None and dm.mix_excluded == 1
    plain = CADDataModule(root=str(data["root"]), batch_size=8)
    assert plain.training_pool_path is None and plain.training_pool(K) is None


def test_data_without_a_pool_and_bad_values_are_refused_naming_the_key(data, tmp_path):
    """data=deepcad on the same folder has no stream and no mix: refused before any latents
    are read (the checkpoint need not exist)."""
    def run(*overrides):
        cfg = compose_run(["task=train_lgan", "ae_ckpt=missing.ckpt", "data=deepcad",
                           f"data.root={data['root']}", *overrides], tmp_path / "run")
        with pytest.raises(UsageError) as e:
            train_lgan.run(cfg)
        return e.value

    e = run("latents=train+pool")
    assert e.message.startswith("latents=train+pool trains the GAN on latents of the pool "
                                "of procedural models")
    assert "reads its training split alone" in e.message
    assert e.fix.startswith("latents=train, or data=procedural")
    assert "data.mix.share" in e.fix
    assert run("latents=pool").message.startswith("latents=pool trains the GAN")
    e = run("latents=both")
    assert e.message == "latents=both is not a source of the GAN's latents"
    assert "latents=train+pool" in e.fix
    e = run("latents=pool", "latents_pool=0")
    assert e.message == "latents_pool=0 is not a number of pool models"


def test_the_main_job_passes_gan_latents_to_its_gan_stage(data, tmp_path):
    """Off by default; gan_latents / gan_latents_pool reach the stage's task=train_lgan config,
    and a main job whose data has no pool is refused before the autoencoder trains."""
    default = main.gan_stage_cfg(compose_run([], tmp_path / "a"), "ae.ckpt")
    assert (default.latents, default.latents_pool) == ("train", 16384)
    assert default.lgan_batch_size == 64           # the main job's, measured at its budget
    assert main.gan_stage_cfg(compose_run(["gan_batch_size=null"], tmp_path / "n"),
                              "ae.ckpt").lgan_batch_size == 256      # the task's, the paper's
    assert main.gan_stage_cfg(compose_run(["budget=null"], tmp_path / "p"),
                              "ae.ckpt").lgan_batch_size == 256      # the paper's schedule
    assert default.model.validity_weight == 1.0    # the main job's, measured at its budget
    assert main.gan_stage_cfg(compose_run(["gan_validity_weight=2.5"], tmp_path / "v"),
                              "ae.ckpt").model.validity_weight == 2.5
    for off in ("gan_validity_weight=0", "gan_validity_weight=null"):      # the paper's GAN
        assert main.gan_stage_cfg(compose_run([off], tmp_path / "o"),
                                  "ae.ckpt").model.validity_weight == 0.0
    assert main.gan_stage_cfg(compose_run(["budget=null"], tmp_path / "q"),
                              "ae.ckpt").model.validity_weight == 1.0
    cfg = compose_run(["gan_latents=train+pool", "gan_latents_pool=8"], tmp_path / "b")
    stage = main.gan_stage_cfg(cfg, "ae.ckpt")
    assert (stage.latents, stage.latents_pool, stage.ae_ckpt) == ("train+pool", 8, "ae.ckpt")
    assert main.gan_stage_cfg(compose_run(["gan_latents=pool"], tmp_path / "c"),
                              "ae.ckpt").latents_pool == 16384
    run = tmp_path / "main"
    cfg = compose_run(["data=deepcad", f"data.root={data['root']}",
                       "gan_latents=train+pool"], run)
    with pytest.raises(UsageError) as e:
        main.run(cfg)
    assert e.value.message.startswith("gan_latents=train+pool trains the GAN")
    assert e.value.fix.startswith("gan_latents=train")
    assert not run.exists()
    with pytest.raises(UsageError, match="gan_latents_pool=-1 is not a number"):
        main.check_gan_latents(compose_run(["gan_latents=pool", "gan_latents_pool=-1"],
                                           tmp_path / "d"))


def test_a_gan_budget_row_may_set_the_keys():
    gb = benchmark_module()
    assert gb.parse_row("pool 16k: latents=train+pool latents_pool=16384") == (
        "pool 16k", ["latents=train+pool", "latents_pool=16384"])
