"""Procedural models mixed into a real training split (``data.mix``, :mod:`deepcad_lit.data.mix`):
an epoch's count and share, the real models once each, the pool's models in order, none of them
a validation or test vector, the order a seed gives and a resumed run continues, batches as
today's, the mix off as today's loader, the configs, and a short training through the CLI.

The real data is a toy cut of ``cad_json/0001`` (the converted ``.cache/shared0001``): 40
training, 6 validation and 6 test models; the pool is 96 vectors of the stream's generator."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deepcad_lit.data import stream as S
from deepcad_lit.data.convert import pack_vectors
from deepcad_lit.data.dataset import SeededSampler
from deepcad_lit.data.datamodule import CADDataModule, read_split
from deepcad_lit.data.mix import MixSampler, mix_options, procedural_per_epoch
from deepcad_lit.data.store import PACKED_NAME, PackedStore

from test_data_datamodule import CACHE
from test_train_cli import cli

N_POOL, SHARD = 96, 64
N_TRAIN, N_HELD = 40, 6
TWIN = "9999/99999999"          # a validation model whose vector is a pool model's


@pytest.fixture(scope="module")
def pool_dir(tmp_path_factory) -> Path:
    """The mix's pool folder of the tests: 96 vectors-only models, made once."""
    folder = tmp_path_factory.mktemp("mixpool")
    S.ensure_pool(folder, N_POOL, seed=0, checked=False, workers=1, shard=SHARD)
    return folder


@pytest.fixture(scope="module")
def real_root(tmp_path_factory, deepcad_json_dir, split_file, pool_dir) -> Path:
    """A small real data folder: the first ids of folder 0001's release split (converted
    once into the project's cache), and one more validation model that is pool model 5."""
    CADDataModule(root=str(CACHE), split_file=str(split_file),
                  convert_from=str(deepcad_json_dir)).prepare_data()
    real = PackedStore(CACHE / PACKED_NAME)
    split = read_split(split_file)
    keep = {name: [i for i in split[name] if i in real][:n]
            for name, n in (("train", N_TRAIN), ("validation", N_HELD), ("test", N_HELD))}
    pool = PackedStore(S.pool_path(pool_dir, N_POOL))
    root = tmp_path_factory.mktemp("real")
    ids = [i for name in keep for i in keep[name]]
    pack_vectors(root / PACKED_NAME, [*ids, TWIN],
                 [real.get(i) for i in ids] + [pool.get(pool.ids[5])])
    keep["validation"].append(TWIN)
    (root / "train_val_test_split.json").write_text(json.dumps(keep))
    return root


def _dm(root: Path, folder: Path, seed: int = 0, share: float | None = 0.5, **kw
        ) -> CADDataModule:
    mix = None if share is None else {"share": share, "pool": N_POOL, "folder": str(folder),
                                      "workers": 1}
    dm = CADDataModule(root=str(root), batch_size=8, seed=seed, mix=mix, **kw)
    dm.prepare_data()
    dm.setup("fit")
    return dm


def _ids(dm: CADDataModule, epochs) -> list[list[str]]:
    loader = dm.train_dataloader()
    out = []
    for e in epochs:
        loader.sampler.set_epoch(e)
        out.append([i for b in loader for i in b["id"]])
    return out


def _same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        x["id"] == y["id"] and all(torch.equal(x[k], y[k]) for k in ("command", "args", "vec"))
        for x, y in zip(a, b))


# --- an epoch ----------------------------------------------------------------------------------

@pytest.mark.parametrize("share", [0.5, 0.25, 0.8])
def test_an_epoch_is_every_real_model_once_and_its_share_of_procedural_ones(
        real_root, pool_dir, share):
    dm = _dm(real_root, pool_dir, share=share)
    real = dm.split_ids["train"]
    n_proc = procedural_per_epoch(N_TRAIN, share)
    assert len(real) == N_TRAIN and n_proc == {0.5: 40, 0.25: 13, 0.8: 160}[share]
    (epoch,) = _ids(dm, [0])
    assert len(epoch) == len(dm.train_dataloader().sampler) == N_TRAIN + n_proc
    procedural = [i for i in epoch if i.startswith("stream0/")]
    assert len(procedural) == n_proc
    assert abs(len(procedural) / len(epoch) - share) < 0.5 / len(epoch) + 1e-9
    assert sorted(i for i in epoch if not i.startswith("stream0/")) == sorted(real)
    # the procedural ones are the stream's positions of the epoch, drawn from the training seed
    pool_ids = dm.mix_dataset.procedural.ids
    want = S.StreamSampler(len(pool_ids), n_proc, seed=0).indices(0)
    assert sorted(procedural) == sorted(pool_ids[j] for j in want)
    # shuffled together: not all real ones first
    first = [not i.startswith("stream0/") for i in epoch[:N_TRAIN]]
    assert 0 < sum(first) < N_TRAIN


def test_the_pool_goes_on_in_order_across_epochs(real_root, pool_dir):
    dm = _dm(real_root, pool_dir, share=0.5)
    epochs = _ids(dm, range(3))          # 3 x 40 = 120 procedural positions over a pool of 95
    procedural = [[i for i in e if i.startswith("stream0/")] for e in epochs]
    n = len(dm.mix_dataset.procedural)
    assert n == N_POOL - 1               # the twin left out
    first_pass = procedural[0] + procedural[1]                 # positions 0-79 of pass 0
    assert len(set(first_pass)) == len(first_pass) == 80       # none twice within a pass
    assert len(set(sum(procedural, []))) == n                  # the whole pool by epoch 2


# --- held out ----------------------------------------------------------------------------------

def test_no_procedural_model_is_a_validation_or_test_model(real_root, pool_dir, caplog):
    caplog.set_level("INFO", logger="deepcad_lit.data.datamodule")
    dm = _dm(real_root, pool_dir)
    dataset = dm.setup_mix()
    pool = PackedStore(S.pool_path(pool_dir, N_POOL))
    assert dm.mix_excluded == 1 and pool.ids[5] not in dataset.procedural.ids
    held = [i for name in ("validation", "test") for i in dm.split_ids[name]]
    assert TWIN in held and len(held) == 2 * N_HELD + 1
    keys = {S.vector_key(dm.store.get(i)) for i in held}
    assert not {S.vector_key(pool.get(i)) for i in dataset.procedural.ids} & keys
    seen = {i for e in _ids(dm, range(3)) for i in e}
    assert not seen & set(held)
    # validation and test are the real fixed splits, as without the mix
    for loader, name in ((dm.val_dataloader(), "validation"), (dm.test_dataloader(), "test")):
        assert [i for b in loader for i in b["id"]] == dm.split_ids[name]
    assert [i for b in dm.dataloader("train", shuffle=False) for i in b["id"]] == \
        dm.split_ids["train"]
    (line,) = [r.getMessage() for r in caplog.records if r.getMessage().startswith("mix: ")]
    assert f"{N_TRAIN} real + {N_TRAIN} procedural" in line and str(pool_dir) in line
    assert "1 left out" in line


# --- the order ---------------------------------------------------------------------------------

def test_a_seed_reproduces_the_mix_another_seed_differs(real_root, pool_dir):
    def batches(seed, epochs=range(2)):
        loader = _dm(real_root, pool_dir, seed=seed).train_dataloader()
        out = []
        for e in epochs:
            loader.sampler.set_epoch(e)
            out += list(loader)
        return out
    a, b, c = batches(0), batches(0), batches(1)
    assert _same(a, b)
    ids = lambda bs: [i for x in bs for i in x["id"]]          # noqa: E731
    assert ids(a) != ids(c)
    assert {i for i in ids(a) if i.startswith("stream")} != \
        {i for i in ids(c) if i.startswith("stream")}          # other pool models too
    half = len(ids(a)) // 2
    assert ids(a)[:half] != ids(a)[half:]                     # each epoch its own order


def test_set_epoch_resumes_where_the_run_was():
    run = MixSampler(30, 200, 30, seed=7)
    epochs = [list(run) for _ in range(4)]                   # no set_epoch: one epoch a pass
    resumed = MixSampler(30, 200, 30, seed=7)
    resumed.set_epoch(2)
    assert list(resumed) == epochs[2] and list(resumed) == epochs[3]
    assert epochs[1] != epochs[0]
    # item seeds (augmentation): the same order, a seed per sample, reproduced on resume
    seeded = MixSampler(30, 200, 30, seed=7, item_seeds=True)
    seeded.set_epoch(2)
    pairs = list(seeded)
    assert [i for i, _ in pairs] == epochs[2] and len({s for _, s in pairs}) == 60
    again = MixSampler(30, 200, 30, seed=7, item_seeds=True)
    again.set_epoch(2)
    assert list(again) == pairs


# --- the batches, and the mix off --------------------------------------------------------------

@pytest.mark.parametrize("representation,augment", [("ours", False), ("ours", True),
                                                    ("regr", False)])
def test_mixed_batches_look_like_todays(real_root, pool_dir, representation, augment):
    dm = _dm(real_root, pool_dir, representation=representation, augment=augment)
    today = next(iter(dm.dataloader("train")))
    mixed = list(dm.train_dataloader())
    assert mixed[0].keys() == today.keys()
    for batch in mixed:
        for key in ("command", "args", "vec"):
            assert batch[key].dtype == today[key].dtype
            assert batch[key].shape[1:] == today[key].shape[1:]
    ds = dm.mix_dataset
    if not augment:          # an item is its vector through the representation, either half
        for index in (0, ds.n_real):
            item = ds[index]
            part = ds.real if index == 0 else ds.procedural
            vec = part.store.get(item["id"])
            enc = dm.representation.encode(vec)
            assert np.array_equal(item["command"][:len(vec)], enc[:, 0])
            assert np.allclose(item["args"][:len(vec)], enc[:, 1:])
    else:                    # both halves are augmented, seeded by the sampler
        assert ds.real.augmenter is not None and ds.procedural.augmenter is not None
        assert isinstance(next(iter(dm.train_dataloader().sampler)), tuple)
        again = list(_dm(real_root, pool_dir, representation=representation,
                         augment=augment).train_dataloader())
        assert _same(mixed, again)


@pytest.mark.parametrize("augment", [False, True])
def test_the_mix_off_is_todays_loader(real_root, pool_dir, augment):
    plain = CADDataModule(root=str(real_root), batch_size=8, augment=augment)
    plain.setup("fit")
    today = plain.train_dataloader()
    want = [list(today) for _ in range(2)]                     # epochs 0 and 1
    for mix in (None, {"share": None}, {"share": 0, "pool": N_POOL, "folder": str(pool_dir)}):
        dm = CADDataModule(root=str(real_root), batch_size=8, augment=augment, mix=mix)
        dm.prepare_data()
        dm.setup("fit")
        assert dm.mix is None
        loader = dm.train_dataloader()
        assert isinstance(loader.sampler, SeededSampler)
        assert [_same(w, list(loader)) for w in want] == [True, True]
        assert dm.mix_dataset is None


def test_mix_options_and_where_it_does_not_apply(real_root, pool_dir, tmp_path):
    assert mix_options(None) is None and mix_options({"share": None}) is None
    opts = mix_options({"share": 0.5, "root": "/data/procedural"})
    assert opts["pool"] == 65536 and opts["seed"] == 0 and opts["checked"] is False
    for bad, match in (({"share": 0.5, "size": 3}, "unknown data.mix options"),
                       ({"share": 1.0, "root": "x"}, "0 < share < 1"),
                       ({"share": -0.2, "root": "x"}, "0 < share < 1"),
                       ({"share": 0.5}, "needs root")):
        with pytest.raises(ValueError, match=match):
            mix_options(bad)
    with pytest.raises(ValueError, match="procedural already"):
        CADDataModule(root=str(tmp_path), generate={"n": 8},
                      mix={"share": 0.5, "root": str(tmp_path)})
    dm = CADDataModule(root=str(real_root), points={"n": 64},
                       mix={"share": 0.5, "folder": str(pool_dir)})
    assert dm.mix is None                     # point clouds: the real split, said in the log
    empty = tmp_path / "empty"
    empty.mkdir()
    pack_vectors(empty / PACKED_NAME, ["0000/00000001"],
                 [PackedStore(real_root / PACKED_NAME).get(TWIN)])
    (empty / "train_val_test_split.json").write_text(json.dumps(
        {"train": [], "validation": [], "test": ["0000/00000001"]}))
    with pytest.raises(ValueError, match="no real training model"):
        _dm(empty, pool_dir).train_dataloader()


# --- the configs and the CLI -------------------------------------------------------------------

def test_the_configs_compose_the_mix(monkeypatch, tmp_path):
    from hydra.utils import instantiate

    from deepcad_lit.tasks import equal_budget
    from test_experiment_main import ROOT, compose_run, training_cfg

    run = tmp_path / "run"
    cfg = compose_run(["task=train", "data=shared0001", "+experiment=main",
                       "data.mix.share=0.5", "++trainer.max_steps=3"], run)
    dm = instantiate(cfg.data)
    assert dm.mix["share"] == 0.5 and dm.mix["pool"] == 65536
    assert dm.batch_size == 64 and dm.split_ids == {}        # nothing read yet
    # the same pool file as data=procedural's stream
    stream = instantiate(compose_run(["task=train"], run).data)
    assert dm.mix_path == stream.stream_path
    assert dm.mix_path == ROOT / "data" / "procedural" / "stream" / "seed0-vectors" / \
        "pool_65536.h5"
    for data in ("shared0001", "deepcad", "procedural"):     # off by default
        assert instantiate(compose_run(["task=train", f"data={data}"], run).data).mix is None
    with pytest.raises(Exception, match="procedural already"):
        instantiate(compose_run(["task=train", "data.mix.share=0.5"], run).data)
    # the lever row's benchmark hands the mix to the training it runs
    bench = compose_run(["task=equal_budget", "budget=15", "data=shared0001", "+experiment=main",
                         "data.mix.share=0.5"], run)
    trained = training_cfg(monkeypatch, lambda c, d: equal_budget.run(c), bench, run)
    assert instantiate(trained.data).mix["share"] == 0.5


def test_training_on_the_mix_through_the_cli(real_root, pool_dir, tmp_path):
    """A tiny run on the toy real data mixed half and half: 2 epochs of 40 + 40 models at
    batch 16, the mix said in the log and kept in the checkpoint."""
    run = tmp_path / "run"
    proc = cli(["task=train", "data=deepcad", f"data.root={real_root}", "data.batch_size=16",
                "data.num_workers=0", "data.mix.share=0.5", f"data.mix.pool={N_POOL}",
                f"data.mix.folder={pool_dir}", "data.mix.workers=1", "model=autoencoder_tiny",
                "trainer.max_epochs=2", "logger=csv", "test=false", f"hydra.run.dir={run}"])
    assert f"mix: {N_TRAIN} real + {N_TRAIN} procedural" in proc.stdout + proc.stderr
    assert json.loads((run / "metrics.json").read_text())["global_step"] == 10
    state = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu",
                       weights_only=True)
    assert state["datamodule_hyper_parameters"]["mix"]["share"] == 0.5
