"""Procedural clouds mixed into the point-cloud encoder's training split (``points.mix``,
:mod:`deepcad_lit.data.mix`): an epoch's share, the real clouds once each, the procedural
clouds sampled from their solids and in the encoder's frame, their targets the frozen
autoencoder's z of their vectors, the pool made once and reused (and grown by what it lacks),
a model whose solid fails (or times out) left out, counted and not tried again, validation and
test the real splits, bad options refused, the mix off as today's loader, the configs, and a
short training.

The "real" data is 12 models of the project's generator in a fixed split (the mix only needs a
split with clouds); the pool is 10 checked models of the stream's seed space, their clouds of
256 points sampled in this process (``points.workers=0``)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.points import build_and_sample_normals, split_points_normals
from deepcad_lit.data import mix as X
from deepcad_lit.data.convert import pack_vectors
from deepcad_lit.data.dataset import SeededSampler, pad_encoded
from deepcad_lit.data.datamodule import CADDataModule, point_options
from deepcad_lit.data.pointclouds import PointCloudStore
from deepcad_lit.data.store import PackedStore

from test_lit_pc2cad import NET, ae_ckpt  # noqa: F401  (the tiny autoencoder's fixture)

N_MODELS, N_POOL, N_POINTS, SUBSAMPLE = 12, 10, 256, 128
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def real(tmp_path_factory) -> Path:
    """A small data folder with a fixed split (cad_json, vectors.h5) standing for real data."""
    from deepcad_lit.data.convert import pack_tree
    from deepcad_lit.data.procedural import generate_dataset
    root = tmp_path_factory.mktemp("real")
    generate_dataset(root, N_MODELS, seed=0, workers=1)
    pack_tree(root)
    return root


@pytest.fixture(scope="module")
def procedural(tmp_path_factory) -> Path:
    """The procedural data root whose stream/ holds the pool (made by the first DataModule)."""
    return tmp_path_factory.mktemp("procedural")


def _points(procedural: Path | None, share: float | None = 0.5, **kw) -> dict:
    mix = {"share": share, "pool": N_POOL, "root": str(procedural)}
    opts = {"n": N_POINTS, "subsample": SUBSAMPLE, "workers": 0, "progress": False, "mix": mix}
    opts.update(kw)
    return opts


def _dm(real: Path, points: dict, seed: int = 0) -> CADDataModule:
    dm = CADDataModule(root=str(real), batch_size=4, seed=seed, points=points)
    dm.prepare_data()
    dm.setup("fit")
    return dm


def _epochs(dm: CADDataModule, epochs) -> list[list[dict]]:
    loader = dm.train_dataloader()
    out = []
    for e in epochs:
        loader.sampler.set_epoch(e)
        out.append(list(loader))
    return out


def _items(batches: list[dict]) -> list[tuple[str, torch.Tensor]]:
    return [(i, p) for b in batches for i, p in zip(b["id"], b["points"])]


def _is_pool(mid: str) -> bool:
    return mid.startswith("stream0/")


# --- an epoch ----------------------------------------------------------------------------------

@pytest.mark.parametrize("share", [0.5, 0.25])
def test_an_epoch_is_every_real_cloud_once_and_its_share_of_procedural_ones(
        real, procedural, share):
    dm = _dm(real, _points(procedural, share))
    n_real = len(dm.split_ids["train"])
    n_proc = X.procedural_per_epoch(n_real, share)
    assert n_real >= 8 and n_proc >= 3
    e0, e1 = (_items(e) for e in _epochs(dm, [0, 1]))
    for epoch in (e0, e1):
        ids = [i for i, _ in epoch]
        pool = [i for i in ids if _is_pool(i)]
        assert len(ids) == n_real + n_proc and len(pool) == n_proc
        assert abs(len(pool) / len(ids) - share) < 0.5 / len(ids) + 1e-9
        assert sorted(i for i in ids if not _is_pool(i)) == sorted(dm.split_ids["train"])
    # the procedural clouds: the training subset, in the box frame (centred, half-extent 0.75)
    for mid, cloud in e0:
        assert cloud.shape == (SUBSAMPLE, 6)
        lo, hi = cloud[:, :3].min(0).values.numpy(), cloud[:, :3].max(0).values.numpy()
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
        assert (hi - lo).max() / 2 == pytest.approx(0.75, rel=1e-5)
    # ... drawn anew each epoch, as the real ones are
    first, second = dict(e0), dict(e1)
    both = [i for i in first if i in second]
    if share == 0.5:                 # the pool's next pass: its models again, other points
        assert any(_is_pool(i) for i in both)
    assert all(not torch.equal(first[i], second[i]) for i in both)
    # validation and test: the real fixed splits
    for loader, name in ((dm.val_dataloader(), "validation"), (dm.test_dataloader(), "test")):
        assert [i for b in loader for i in b["id"]] == dm.split_ids[name]


def test_the_procedural_clouds_are_their_vectors_solids(real, procedural):
    """As cached (frame=dataset, no subset): each pool model's cloud is its vector's solid
    sampled, the vector the item carries (and the target encodes)."""
    dm = _dm(real, _points(procedural, frame="dataset", subsample=None))
    vectors, cache = dm.points_mix_paths()
    assert vectors == procedural / "stream" / "seed0-checked" / f"pool_{N_POOL}.h5"
    assert cache == vectors.parent / f"points_vec_{N_POINTS}.h5"
    dataset = dm.setup_points_mix().procedural
    pool, clouds = PackedStore(vectors), PointCloudStore(cache)
    mid = dataset.ids[0]
    item = dataset[0]
    vec = pool.get(mid)
    np.testing.assert_array_equal(item["vec"][:len(vec)], vec)
    np.testing.assert_array_equal(item["points"], clouds.get(mid))
    again = split_points_normals(build_and_sample_normals(vec, N_POINTS, seed=0))
    np.testing.assert_allclose(item["points"], again, atol=1e-6)


# --- the targets -------------------------------------------------------------------------------

def test_the_targets_are_the_frozen_autoencoders_z_of_the_pool_vectors(real, procedural,
                                                                       ae_ckpt):  # noqa: F811
    from deepcad_lit.lit import PointCloudEncoderModule
    from deepcad_lit.models import PointNet2Encoder

    dm = _dm(real, _points(procedural))
    module = PointCloudEncoderModule(
        str(ae_ckpt), net=lambda out_dim: PointNet2Encoder(out_dim=out_dim, **NET))
    (epoch,) = _epochs(dm, [0])
    batch = next(b for b in epoch if any(map(_is_pool, b["id"])) and
                 not all(map(_is_pool, b["id"])))
    z = module.target(batch)
    pool = PackedStore(dm.points_mix_paths()[0])
    rep = dm.representation
    for row, mid in enumerate(batch["id"]):
        if not _is_pool(mid):
            continue
        command, args = pad_encoded(rep.encode(pool.get(mid)), rep.quantized, M.MAX_TOTAL_LEN)
        want = module.ae.encode(torch.from_numpy(command)[None], torch.from_numpy(args)[None])
        torch.testing.assert_close(z[row], want[0], atol=1e-5, rtol=1e-5)
    # a batch of known and new models: the known keep their z, the new are encoded alone
    other = next(b for b in epoch if not set(b["id"]) & set(batch["id"]))
    mixed = {k: torch.cat([batch[k][:2], other[k][:2]]) for k in ("command", "args")}
    mixed["id"] = batch["id"][:2] + other["id"][:2]
    known = {i: module._z_cache[i].clone() for i in batch["id"][:2]}
    z2 = module.target(mixed)
    for row, mid in enumerate(mixed["id"][:2]):
        assert torch.equal(z2[row], known[mid])
    fresh = module.ae.encode(other["command"][:2], other["args"][:2])
    torch.testing.assert_close(z2[2:], fresh, atol=1e-5, rtol=1e-5)


# --- the pool: made once, reused, grown, failures left out ---------------------------------------

def test_the_pool_is_reused_by_a_second_run_and_grown_by_what_it_lacks(real, procedural,
                                                                         monkeypatch):
    import deepcad_lit.cad.workers as W

    first = _dm(real, _points(procedural))
    vectors, cache = first.points_mix_paths()
    stamps = {p: p.stat().st_mtime_ns for p in (vectors, cache)}

    def no_sampling(*a, **k):
        raise AssertionError("the pool's clouds were sampled again")

    def no_pool(*a, **k):
        raise AssertionError("the pool's vectors were made again")
    with monkeypatch.context() as m:
        m.setattr(W, "sample_clouds", no_sampling)
        m.setattr(X, "ensure_pool", no_pool)
        again = _dm(real, _points(procedural))
        assert again.setup_points_mix().procedural.ids == first.setup_points_mix().procedural.ids
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # a larger pool of the same seed: its new models alone are sampled, into the same cache
    sampled = []
    real_sample = W.sample_clouds

    def counting(items, *a, **k):
        sampled.extend(items)
        return real_sample(items, *a, **k)
    monkeypatch.setattr(W, "sample_clouds", counting)
    bigger = _dm(real, _points(procedural, mix={"share": 0.5, "pool": N_POOL + 2,
                                                "root": str(procedural)}))
    assert bigger.points_mix_paths()[1] == cache
    assert sorted(sampled) == [f"stream0/{N_POOL:08d}", f"stream0/{N_POOL + 1:08d}"]
    assert len(bigger.setup_points_mix().procedural) == N_POOL + 2


def test_a_model_whose_solid_fails_is_left_out_and_counted(real, procedural, tmp_path, caplog,
                                                          monkeypatch):
    """A pool of its own (``points.mix.folder``): the 10 models, one whose vector has lost its
    extrusions (no solid), one whose sampling times out (as the workers report it) and one
    whose vector is a validation model's. None stops the run; a rerun samples nothing."""
    import deepcad_lit.cad.workers as W

    base = _dm(real, _points(procedural))
    vectors, cache = base.points_mix_paths()
    pool = PackedStore(vectors)
    good = pool.get(pool.ids[0])
    broken = good[good[:, 0] != M.EXT_IDX]               # sketches, nothing extruded
    held = base.split_ids["validation"][0]
    ids = [*pool.ids, "stream0/broken", "stream0/slow", "stream0/twin"]
    folder = tmp_path / "pool"
    folder.mkdir()
    pack_vectors(folder / f"pool_{len(ids)}.h5", ids,
                 [pool.get(i) for i in pool.ids] + [broken, good, base.store.get(held)])
    shutil.copy(cache, folder / cache.name)              # the 10 are sampled already
    real_sample = W.sample_clouds

    def slow(items, *a, **k):
        out = real_sample({m: v for m, v in items.items() if m != "stream0/slow"}, *a, **k)
        if "stream0/slow" in items:
            out["stream0/slow"] = W.CloudResult(None, "timeout after 60.0 s", 60.0)
        return out
    monkeypatch.setattr(W, "sample_clouds", slow)
    caplog.set_level(logging.INFO, logger="deepcad_lit.data.datamodule")
    options = _points(None, mix={"share": 0.5, "pool": len(ids), "folder": str(folder)})
    dm = _dm(real, options)
    dataset = dm.setup_points_mix()
    clouds = PointCloudStore(folder / cache.name)
    assert {"stream0/broken", "stream0/slow"} <= set(clouds.failed)
    assert "stream0/broken" not in clouds and "stream0/twin" in clouds
    assert dm.points_mix_no_cloud == 2 and dm.points_mix_excluded == 1
    assert sorted(dataset.procedural.ids) == sorted(pool.ids)
    seen = {i for e in _epochs(dm, range(3)) for b in e for i in b["id"]}
    assert not seen & {"stream0/broken", "stream0/slow", "stream0/twin"}
    (line,) = [r.getMessage() for r in caplog.records
               if r.getMessage().startswith("points.mix: ")]
    assert "2 without a cloud" in line and "1 left out" in line

    def no_sampling(*a, **k):
        raise AssertionError("a failed model was tried again")
    monkeypatch.setattr(W, "sample_clouds", no_sampling)
    assert len(_dm(real, options).setup_points_mix().procedural) == len(pool.ids)


# --- the options, and the mix off --------------------------------------------------------------

def test_points_mix_options_are_checked(real, tmp_path):
    opts = point_options({"mix": {"share": 0.5, "root": "/data/procedural"}})["mix"]
    assert opts == {**X.CLOUD_MIX_DEFAULTS, "share": 0.5, "root": "/data/procedural"}
    assert opts["pool"] == 8192 and opts["checked"] is True
    for mix in (None, {"share": None}, {"share": 0, "root": "x"}):
        assert point_options({"mix": mix})["mix"] is None
    for bad, match in (({"share": 0.5, "root": "x", "size": 3}, r"unknown points.mix options"),
                       ({"share": 1.5, "root": "x"}, r"points.mix.share=1.5.*0 < share < 1"),
                       ({"share": 0.5, "root": "x", "pool": 0}, r"points.mix.pool=0"),
                       ({"share": 0.5}, r"points.mix needs root")):
        with pytest.raises(ValueError, match=match):
            CADDataModule(root=str(real), points={"mix": bad})
    with pytest.raises(ValueError, match="procedural already"):
        CADDataModule(root=str(tmp_path), generate={"n": 8},
                      points={"mix": {"share": 0.5, "root": str(tmp_path)}})


def test_the_mix_off_is_todays_loader(real, tmp_path):
    plain = _dm(real, {k: v for k, v in _points(None).items() if k != "mix"})
    want = [_items(e) for e in _epochs(plain, [0, 1])]
    untouched = tmp_path / "procedural"
    for mix in (None, {"share": None}, {"share": 0, "pool": N_POOL, "root": str(untouched)}):
        dm = _dm(real, _points(None, mix=mix))
        assert dm.points_mix is None
        assert isinstance(dm.train_dataloader().sampler, SeededSampler)
        got = [_items(e) for e in _epochs(dm, [0, 1])]
        assert [[i for i, _ in e] for e in got] == [[i for i, _ in e] for e in want]
        assert all(torch.equal(a, b) for e, f in zip(got, want)
                   for (_, a), (_, b) in zip(e, f))
        assert dm.points_mix_dataset is None
    assert not untouched.exists()


# --- the configs and a training ----------------------------------------------------------------

def test_the_configs_list_the_keys_and_the_experiment_turns_the_mix_on(tmp_path):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from deepcad_lit.tasks.train_pc2cad import build_datamodule
    from test_train_cli import compose_run

    task = OmegaConf.load(ROOT / "conf" / "task" / "train_pc2cad.yaml").points.mix
    assert set(task) == set(X.CLOUD_MIX_DEFAULTS)
    assert {k: task[k] for k in task if k != "root"} == \
        {k: v for k, v in X.CLOUD_MIX_DEFAULTS.items() if k != "root"}
    base = ["task=train_pc2cad", "ae_ckpt=x", "data=shared0001"]
    cfg = compose_run([*base, "+experiment=pc2cad_mix"], tmp_path / "a")
    small = compose_run([*base, "+experiment=pc2cad_small_data"], tmp_path / "b")
    assert cfg.points.mix.share == 0.5 and small.points.mix.share is None
    rest = lambda c: {k: v for k, v in OmegaConf.to_container(c.points).items()  # noqa: E731
                      if k != "mix"}
    assert rest(cfg) == rest(small)
    for key in ("encoder", "data", "batch_size", "monitor"):
        assert OmegaConf.select(cfg, key) == OmegaConf.select(small, key), key
    dm = build_datamodule(cfg)
    assert dm.points_mix["share"] == 0.5 and dm.split_ids == {}           # nothing read yet
    vectors, clouds = dm.points_mix_paths()
    assert vectors == Path(cfg.paths.data_dir) / "procedural" / "stream" / "seed0-checked" / \
        "pool_8192.h5"
    assert clouds == vectors.parent / "points_vec_8192.h5"
    assert instantiate(small.data, points=OmegaConf.to_container(small.points)).points_mix \
        is None
    # the row's override on its own
    row = compose_run([*base, "+experiment=pc2cad_small_data", "points.mix.share=0.25",
                       "points.mix.pool=32768"], tmp_path / "c")
    assert build_datamodule(row).points_mix_paths()[0].name == "pool_32768.h5"


def test_training_on_the_mix_through_the_task(real, procedural, ae_ckpt,  # noqa: F811
                                              tmp_path):
    """train_pc2cad.run: one epoch of the real clouds and as many procedural ones at batch 4,
    what the pool gave in metrics.json."""
    from deepcad_lit.tasks import train_pc2cad
    from test_train_cli import compose_run

    net = ["encoder.net.centres=[64,32,16]", "encoder.net.k=8", "encoder.net.head=[64]",
           "encoder.net.mlps=[[8,8,16],[16,16,32],[32,32,64],[64,64,128]]"]
    cfg = compose_run([
        "task=train_pc2cad", f"ae_ckpt={ae_ckpt}", "data=procedural", f"data.root={real}",
        "data.generate=null", "data.stream.enabled=false", "data.num_workers=0", "logger=none",
        "batch_size=4", "epochs=1", "test=false", "callbacks=model_checkpoint",
        f"points.n={N_POINTS}", f"points.subsample={SUBSAMPLE}", "points.workers=0",
        "points.progress=false", "points.mix.share=0.5", f"points.mix.pool={N_POOL}",
        f"points.mix.root={procedural}", *net], tmp_path / "run")
    result = train_pc2cad.run(cfg)
    n_real = result["train_models"]
    assert result["global_step"] == -(-(2 * n_real) // 4)
    assert result["points"]["mix"]["share"] == 0.5
    vectors = procedural / "stream" / "seed0-checked" / f"pool_{N_POOL}.h5"
    assert result["points_mix"] == {"pool": str(vectors),
                                    "clouds": str(vectors.parent / f"points_vec_{N_POINTS}.h5"),
                                    "models": N_POOL, "without_cloud": 0, "held_out": 0}
    written = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert written["points_mix"]["models"] == N_POOL
