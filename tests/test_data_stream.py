"""The built-in data as a stream (``data.stream``, :mod:`deepcad_lit.data.stream`): the pool's
seed space, its files (the same whatever the workers, resumable), the order a seed gives,
the held-out vectors left out, batches as today's, and a short training through the CLI."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.json_io import parse_json
from deepcad_lit.data import stream as S
from deepcad_lit.data.convert import pack_vectors
from deepcad_lit.data.datamodule import CADDataModule
from deepcad_lit.data.procedural import generate_dataset, model_rng, sample_model
from deepcad_lit.data.store import PACKED_NAME, PackedStore

from test_train_cli import cli

N_FIXED, N_POOL, SHARD = 60, 96, 64   # 54 / 3 / 3 fixed models; a pool of 2 shards (64 + 32)


@pytest.fixture(scope="module")
def fixed_root(tmp_path_factory) -> Path:
    """A procedural data folder of 60 models, as data=procedural makes it."""
    root = tmp_path_factory.mktemp("fixed60")
    CADDataModule(root=str(root), generate={"n": N_FIXED, "seed": 0, "workers": 1}).prepare_data()
    return root


@pytest.fixture(scope="module")
def pool_dir(tmp_path_factory) -> Path:
    """The stream's folder of the tests: its pool of 96 vectors-only models, made once."""
    folder = tmp_path_factory.mktemp("pool")
    S.ensure_pool(folder, N_POOL, seed=0, checked=False, workers=1, shard=SHARD)
    return folder


def _dm(root: Path, folder: Path, seed: int = 0, **stream) -> CADDataModule:
    opts = {"enabled": True, "pool": N_POOL, "checked": False, "folder": str(folder),
            "workers": 1, **stream}
    dm = CADDataModule(root=str(root), generate={"n": N_FIXED, "seed": 0, "workers": 1},
                       batch_size=8, seed=seed, stream=opts)
    dm.prepare_data()
    dm.setup("fit")
    return dm


def _epochs(dm: CADDataModule, epochs: range) -> list[dict]:
    loader = dm.train_dataloader()
    out = []
    for e in epochs:
        loader.sampler.set_epoch(e)
        out += list(loader)
    return out


def _same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        x["id"] == y["id"] and all(torch.equal(x[k], y[k]) for k in ("command", "args", "vec"))
        for x, y in zip(a, b))


# --- the seed space and the pool ------------------------------------------------------------

def test_pool_models_come_from_a_seed_space_of_their_own():
    for i in range(5):
        fixed = parse_json(sample_model(model_rng(0, i))).to_vector("release")
        pool = parse_json(sample_model(S.stream_rng(0, i))).to_vector("release")
        assert not np.array_equal(fixed, pool)
    # numpy pads a short entropy with zeros: a third word 0 would be the fixed data's seed
    assert S.STREAM_SPACE != 0
    a = np.random.SeedSequence([3, 7, 0]).generate_state(4)
    assert np.array_equal(a, np.random.SeedSequence([3, 7]).generate_state(4))
    b = np.random.SeedSequence([3, 7, S.STREAM_SPACE]).generate_state(4)
    assert not np.array_equal(a, b)
    assert not re.fullmatch(r"\d{4}/\d{8}", S.stream_id(0, 12))


def test_pool_is_the_same_whatever_the_workers_and_resumes(pool_dir, tmp_path):
    one = PackedStore(S.pool_path(pool_dir, N_POOL))
    assert one.ids == [S.stream_id(0, i) for i in range(N_POOL)]
    two = PackedStore(S.ensure_pool(tmp_path, N_POOL, seed=0, checked=False, workers=2,
                                    shard=SHARD))
    assert two.ids == one.ids
    assert all(np.array_equal(one.get(i), two.get(i)) for i in one.ids)
    for mid in one.ids[:8]:            # model i is its own seed's draw
        i = int(mid.split("/")[1])
        want = parse_json(sample_model(S.stream_rng(0, i))).to_vector("release")
        assert np.array_equal(one.get(mid), want)
    # a killed run: one shard and the pool gone; the rest is kept, the same pool comes back
    shards = sorted(tmp_path.glob("shard_*.h5"))
    assert len(shards) == 2
    kept = shards[0].stat().st_mtime_ns
    shards[1].unlink()
    S.pool_path(tmp_path, N_POOL).unlink()
    again = PackedStore(S.ensure_pool(tmp_path, N_POOL, seed=0, checked=False, workers=1,
                                      shard=SHARD))
    assert shards[0].stat().st_mtime_ns == kept
    assert json.loads((tmp_path / S.REPORT_NAME).read_text())["resumed_shards"] == 1
    assert all(np.array_equal(one.get(i), again.get(i)) for i in one.ids)
    # a folder of another kind of pool is refused, not mixed
    with pytest.raises(ValueError, match="holds a stream pool"):
        S.ensure_pool(tmp_path, N_POOL, seed=0, checked=True, workers=1, shard=SHARD)


def test_a_checked_pool_is_the_fixed_data_sets_kind_of_model(tmp_path):
    store = PackedStore(S.ensure_pool(tmp_path, 6, seed=1, checked=True, workers=1))
    from deepcad_lit.data.procedural import draw_model
    for mid in store.ids:
        i = int(mid.split("/")[1])
        want = parse_json(draw_model(S.stream_rng(1, i)).doc).to_vector("release")
        assert np.array_equal(store.get(mid), want)


# --- the order -------------------------------------------------------------------------------

def test_sampler_passes_cover_the_pool_and_set_epoch_resumes():
    s = S.StreamSampler(50, 20, seed=3)
    first = np.concatenate([s.indices(e) for e in range(5)])      # 100 positions: 2 passes
    assert sorted(first[:50]) == list(range(50)) and sorted(first[50:]) == list(range(50))
    assert not np.array_equal(first[:50], first[50:])            # each pass its own order
    again = S.StreamSampler(50, 20, seed=3)
    again.set_epoch(3)
    assert list(again) == s.indices(3).tolist()
    assert list(again) == s.indices(4).tolist()                   # then the next epoch
    other = S.StreamSampler(50, 20, seed=4)
    assert not np.array_equal(other.indices(0), s.indices(0))
    with_seeds = list(S.StreamSampler(50, 20, seed=3, item_seeds=True))
    assert [i for i, _ in with_seeds] == s.indices(0).tolist()
    assert len({seed for _, seed in with_seeds}) == 20


def test_a_seed_reproduces_the_stream_and_another_seed_differs(fixed_root, pool_dir):
    a = _epochs(_dm(fixed_root, pool_dir, seed=0), range(3))
    b = _epochs(_dm(fixed_root, pool_dir, seed=0), range(3))
    c = _epochs(_dm(fixed_root, pool_dir, seed=1), range(3))
    assert _same(a, b)
    ids_a = [i for x in a for i in x["id"]]
    assert ids_a != [i for x in c for i in x["id"]]
    # an epoch is as long as the training split; the epochs go on through the pool
    dm = _dm(fixed_root, pool_dir)
    n_train = len(dm.split_ids["train"])
    assert len(dm.train_dataloader().sampler) == n_train == 54
    assert len(ids_a) == 3 * n_train
    assert len(set(ids_a[:len(dm.stream_dataset)])) == len(dm.stream_dataset)
    assert all(i.startswith("stream0/") for i in ids_a)


# --- held out, and the batches ---------------------------------------------------------------

def test_no_stream_model_is_a_validation_or_test_model(fixed_root, pool_dir, tmp_path):
    dm = _dm(fixed_root, pool_dir)
    held = {name: dm.split_ids[name] for name in ("validation", "test")}
    keys = {S.vector_key(dm.store.get(i)) for ids in held.values() for i in ids}
    stream = dm.setup_stream()
    assert not set(stream.ids) & {i for ids in held.values() for i in ids}
    assert not {S.vector_key(stream.store.get(i)) for i in stream.ids} & keys
    # a pool model that is a validation model's vector is left out of the stream
    pool = PackedStore(S.pool_path(pool_dir, N_POOL))
    fixed = PackedStore(fixed_root / PACKED_NAME)
    twin = pool.ids[5]
    ids = [*fixed.ids, "9999/99999999"]
    store = tmp_path / "with_twin.h5"
    pack_vectors(store, ids, [fixed.get(i) for i in fixed.ids] + [pool.get(twin)])
    split = json.loads((fixed_root / "train_val_test_split.json").read_text())
    split["validation"] = [*split["validation"], "9999/99999999"]
    dm = CADDataModule(root=str(fixed_root), store=str(store), split_override=split,
                       generate={"n": N_FIXED, "seed": 0, "workers": 1}, batch_size=8,
                       stream={"enabled": True, "pool": N_POOL, "checked": False,
                               "folder": str(pool_dir)})
    dm.prepare_data()
    dm.setup("fit")
    assert twin not in dm.setup_stream().ids and dm.stream_excluded >= 1
    assert len(dm.stream_dataset) == N_POOL - dm.stream_excluded


@pytest.mark.parametrize("representation,augment", [("ours", False), ("ours", True),
                                                    ("rel", False), ("regr", False)])
def test_stream_batches_look_like_todays(fixed_root, pool_dir, representation, augment):
    dm = CADDataModule(root=str(fixed_root), generate={"n": N_FIXED, "seed": 0, "workers": 1},
                       batch_size=8, representation=representation, augment=augment,
                       stream={"enabled": True, "pool": N_POOL, "checked": False,
                               "folder": str(pool_dir)})
    dm.prepare_data()
    dm.setup("fit")
    today = next(iter(dm.dataloader("train")))
    streamed = list(dm.train_dataloader())
    assert streamed[0].keys() == today.keys()
    for batch in streamed:
        for key in ("command", "args", "vec"):
            assert batch[key].dtype == today[key].dtype
            assert batch[key].shape[1:] == today[key].shape[1:]
        assert len(batch["id"]) == batch["command"].shape[0] <= 8
    # an item is its pool vector through the representation, as a fixed split's item is
    ds = dm.stream_dataset
    if not augment:
        item = ds[0]
        vec = ds.store.get(item["id"])
        enc = dm.representation.encode(vec)
        assert np.array_equal(item["command"][:len(vec)], enc[:, 0])
        assert np.allclose(item["args"][:len(vec)], enc[:, 1:])
        assert np.array_equal(item["vec"][:len(vec)], vec)
    else:                 # mixing gives other vectors than the pool's, now and then
        mixed = [not np.array_equal(v, M.pad_vector(ds.store.get(i)))
                 for b in streamed for v, i in zip(b["vec"].numpy(), b["id"])]
        assert 0 < sum(mixed) < len(mixed)
    # the fixed training split is still what dataloader("train") reads
    assert all(not i.startswith("stream") for i in today["id"])


def test_stream_options_and_where_it_does_not_apply(fixed_root, tmp_path):
    assert S.stream_options(None) is None and S.stream_options({"enabled": False}) is None
    assert S.stream_options(True)["pool"] == S.STREAM_DEFAULTS["pool"]
    with pytest.raises(ValueError, match="unknown data.stream options"):
        S.stream_options({"enabled": True, "size": 3})
    with pytest.raises(ValueError, match="data=procedural"):
        CADDataModule(root=str(tmp_path), stream={"enabled": True})
    dm = CADDataModule(root=str(fixed_root), generate={"n": N_FIXED}, points={"n": 64},
                       stream={"enabled": True})
    assert dm.stream is None                   # point clouds: the fixed split, said in the log


# --- the tasks -------------------------------------------------------------------------------

def test_the_stream_reaches_every_task_that_trains_on_procedural_data(monkeypatch, tmp_path):
    """The stream is on by default in the training config of the main job's stage 1, of
    task=equal_budget and of task=train on data=procedural, and their DataModule streams, from
    a pool of 65,536 for the 2,000 models; data.stream.enabled=false turns it off."""
    from hydra.utils import instantiate

    from deepcad_lit.tasks import equal_budget, main
    from test_experiment_main import compose_run, training_cfg

    on: list[str] = []
    run_dir = tmp_path / "run"
    staged = {"main": (lambda c, d: main.train_autoencoder(c, d), on),
              "equal_budget": (lambda c, d: equal_budget.run(c),
                               ["task=equal_budget", "budget=5.4", "+experiment=main", *on])}
    for name, (job, overrides) in staged.items():
        cfg = training_cfg(monkeypatch, job, compose_run(overrides, run_dir), run_dir)
        dm = instantiate(cfg.data)
        assert dm.stream is not None and dm.stream["pool"] == 65536, name
        assert dm.stream_path.parent == S.pool_folder(dm.root, 0, dm.stream["checked"])
    assert instantiate(compose_run(["task=train", *on], run_dir).data).stream is not None
    off = ["data.stream.enabled=false"]
    for overrides in (off, ["task=train", *off], ["task=equal_budget", "budget=5.4", *off]):
        assert instantiate(compose_run(overrides, run_dir).data).stream is None
    # a smaller data set gets a smaller pool: 32x its models, a power of two
    small = instantiate(compose_run(["task=train", "data.generate.n=48"], run_dir).data)
    assert small.stream["pool"] == 2048


# --- through the CLI ---------------------------------------------------------------------------

def test_training_on_the_stream_through_the_cli_writes_a_checkpoint(fixed_root, tmp_path):
    """The run makes its pool before it fits (vectors only, the default), trains 2 epochs of
    12 stream models and writes its checkpoint, which records the stream."""
    run, folder = tmp_path / "run", tmp_path / "pool"
    proc = cli(["task=train", "data=procedural", f"data.root={fixed_root}",
                f"data.generate.n={N_FIXED}", "data.generate.workers=1", "data.batch_size=4",
                "data.stream.enabled=true", f"data.stream.pool={N_POOL}",
                f"data.stream.folder={folder}", "data.stream.workers=1",
                "data.stream.epoch_size=12", "model=autoencoder_tiny", "trainer.max_epochs=2",
                "logger=csv", "test=false", f"hydra.run.dir={run}"])
    assert "stream: " in proc.stdout + proc.stderr
    pool = PackedStore(S.pool_path(folder, N_POOL))
    assert len(pool) == N_POOL and pool.ids[0] == S.stream_id(0, 0)
    assert json.loads((folder / S.META_NAME).read_text())["checked"] is False
    written = json.loads((run / "metrics.json").read_text())
    assert written["global_step"] == 6                     # 2 epochs of 12 models, batch 4
    last = run / "checkpoints" / "last.ckpt"
    state = torch.load(last, map_location="cpu", weights_only=True)
    assert state["global_step"] == 6
    assert state["datamodule_hyper_parameters"]["stream"]["enabled"] is True
