"""CADDataModule on the real data: ../shared/data cad_json/0001 converted on first use into
the project's cache (``conf/data/shared0001.yaml``), split by the release's split file."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro as M, read_vec, write_vec
from deepcad_lit.data.datamodule import CADDataModule, read_split
from deepcad_lit.data.store import PACKED_NAME

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".cache" / "shared0001"       # where conf/data/shared0001.yaml puts it


@pytest.fixture(scope="module")
def shared0001(deepcad_json_dir, split_file) -> dict:
    """The keyword arguments of a DataModule over the converted folder 0001 (made once)."""
    kwargs = dict(root=str(CACHE), split_file=str(split_file),
                  convert_from=str(deepcad_json_dir), batch_size=64)
    CADDataModule(**kwargs).prepare_data()
    return kwargs


def _dm(kwargs: dict, **extra) -> CADDataModule:
    dm = CADDataModule(**{**kwargs, **extra})
    dm.prepare_data()
    return dm


def _batches(loader, epochs: int = 1) -> list[dict]:
    return [b for _ in range(epochs) for b in loader]


def _same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        x["id"] == y["id"] and torch.equal(x["command"], y["command"])
        and torch.equal(x["args"], y["args"]) for x, y in zip(a, b))


def test_batches_have_the_contract_shapes_and_ranges(shared0001):
    dm = _dm(shared0001)
    dm.setup("fit")
    assert dm.n_args == M.N_ARGS and dm.representation.name == "ours"
    mask = torch.from_numpy(M.CMD_ARGS_MASK)
    seen = 0
    for batch in dm.train_dataloader():
        cmd, args, ids = batch["command"], batch["args"], batch["id"]
        b = len(ids)
        assert cmd.shape == (b, M.MAX_TOTAL_LEN) and cmd.dtype == torch.int64
        assert args.shape == (b, M.MAX_TOTAL_LEN, M.N_ARGS) and args.dtype == torch.int64
        assert all(isinstance(i, str) for i in ids) and 0 < b <= 64
        assert cmd.min() >= 0 and cmd.max() < M.N_COMMANDS
        assert args.min() >= M.PAD_VAL and args.max() < M.ARGS_DIM
        # Unused parameters are -1, used ones are levels; every row after the first EOS is EOS.
        used = mask[cmd]
        assert (args[~used] == M.PAD_VAL).all() and (args[used] >= 0).all()
        first_eos = (cmd == M.EOS_IDX).int().argmax(1)
        after = torch.arange(M.MAX_TOTAL_LEN)[None] >= first_eos[:, None]
        assert (cmd[after] == M.EOS_IDX).all() and (cmd == M.EOS_IDX).any(1).all()
        # the release vector rides along: for "ours" it is the command and args themselves
        assert batch["vec"].shape == (b, M.MAX_TOTAL_LEN, M.N_COLS)
        assert torch.equal(batch["vec"][..., 0], cmd) and torch.equal(batch["vec"][..., 1:], args)
        seen += b
    assert seen == len(dm.split_ids["train"])
    # An item is its stored vector, padded.
    store = dm.store
    item = dm.datasets["train"][0]
    vec = store.get(item["id"])
    assert np.array_equal(item["command"][: len(vec)], vec[:, 0])
    assert np.array_equal(item["args"][: len(vec)], vec[:, 1:])


def test_official_split_is_respected(shared0001, split_file):
    dm = _dm(shared0001)
    dm.setup(None)
    split = read_split(split_file)
    stored = set(dm.store.ids)
    for name in ("train", "validation", "test"):
        expected = [i for i in split[name] if i in stored]
        assert dm.split_ids[name] == expected and expected
        assert dm.dropped[name] == len(split[name]) - len(expected) > 0
    train = {i for b in dm.train_dataloader() for i in b["id"]}
    val = {i for b in dm.val_dataloader() for i in b["id"]}
    test = {i for b in dm.test_dataloader() for i in b["id"]}
    assert train == set(dm.split_ids["train"]) and test == set(dm.split_ids["test"])
    assert not train & test and not train & val and not val & test
    # Ids of the folder that the split does not list are in no split.
    unlisted = stored - set(split["train"]) - set(split["validation"]) - set(split["test"])
    assert unlisted and not unlisted & (train | val | test)


def test_same_seed_same_batches(shared0001):
    a = _batches(_dm(shared0001, seed=3).train_dataloader(), epochs=2)
    b = _batches(_dm(shared0001, seed=3).train_dataloader(), epochs=2)
    c = _batches(_dm(shared0001, seed=4).train_dataloader(), epochs=1)
    assert _same(a, b)
    half = len(a) // 2
    assert not _same(a[:half], a[half:])          # a new order each epoch
    assert not _same(a[:half], c)                 # another seed, another order
    # Validation is in split order, no shuffling.
    val = _batches(_dm(shared0001).val_dataloader())
    assert [i for b in val for i in b["id"]] == _dm_ids(shared0001, "validation")


def _dm_ids(kwargs, split):
    dm = _dm(kwargs)
    dm.setup(None)
    return dm.split_ids[split]


def test_workers_and_stores_give_the_same_batches(shared0001):
    """num_workers=2 and the cad_vec tree give the batches of num_workers=0 and the packed file."""
    base = _batches(_dm(shared0001, max_train=300).train_dataloader())
    workers = _dm(shared0001, max_train=300, num_workers=2)
    loader = workers.train_dataloader()
    assert loader.persistent_workers
    assert _same(base, _batches(loader))
    tree = _dm(shared0001, max_train=300, store=str(CACHE))
    tree.setup("fit")
    assert type(tree.store).__name__ == "TreeStore"
    assert _same(base, _batches(tree.train_dataloader()))


def test_augmentation_is_seeded_and_within_the_format(shared0001):
    a = _batches(_dm(shared0001, augment=True, augment_p=1.0, max_train=256).train_dataloader())
    b = _batches(_dm(shared0001, augment=True, augment_p=1.0, max_train=256).train_dataloader())
    plain = _batches(_dm(shared0001, max_train=256).train_dataloader())
    assert _same(a, b) and not _same(a, plain)
    assert [x["id"] for x in a] == [x["id"] for x in plain]       # same order, other content
    for batch in a:
        cmd, args = batch["command"], batch["args"]
        assert cmd.min() >= 0 and cmd.max() < M.N_COMMANDS
        assert args.min() >= M.PAD_VAL and args.max() < M.ARGS_DIM
    # Augmentation is for train only.
    dm = _dm(shared0001, augment=True)
    dm.setup(None)
    assert dm.datasets["train"].augmenter is not None
    assert dm.datasets["validation"].augmenter is None and dm.datasets["test"].augmenter is None


def test_subsets_ids_and_split_override(shared0001):
    dm = _dm(shared0001, max_train=100, max_val=10, max_test=7)
    dm.setup(None)
    assert [len(dm.split_ids[n]) for n in ("train", "validation", "test")] == [100, 10, 7]
    full = _dm(shared0001)
    full.setup(None)
    assert set(dm.split_ids["train"]) <= set(full.split_ids["train"])
    fixed = full.split_ids["train"][:64]
    only = _dm(shared0001, ids=fixed)
    only.setup(None)
    assert only.split_ids["train"] == fixed and only.split_ids["test"] == []
    over = _dm(shared0001, split_override={"train": fixed, "validation": fixed})
    over.setup(None)
    assert over.split_ids["train"] == over.split_ids["validation"] == fixed
    assert over.split_ids["test"] == full.split_ids["test"]
    assert sum(len(b["id"]) for b in over.train_dataloader()) == 64
    with pytest.raises(ValueError, match="unknown splits"):
        _dm(shared0001, split_override={"training": fixed}).setup(None)


def test_other_representations(shared0001):
    for name, n_args, dtype in (("trans", 18, torch.int64), ("regr", 16, torch.float32)):
        dm = _dm(shared0001, representation=name, max_train=64)
        batch = next(iter(dm.train_dataloader()))
        assert dm.n_args == n_args and batch["args"].dtype == dtype
        assert batch["args"].shape == (64, M.MAX_TOTAL_LEN, n_args)
        assert torch.isfinite(batch["args"].float()).all()
        # the ground truth of the scores is the stored release vector, not a decoded one
        rep, store = dm.representation, dm.store
        for k, mid in enumerate(batch["id"][:8]):
            vec = store.get(mid)
            assert np.array_equal(batch["vec"][k, : len(vec)].numpy(), vec)
            n = len(vec)
            arr = np.concatenate([batch["command"][k, :n, None].numpy(),
                                  batch["args"][k, :n].numpy()], axis=1)
            assert np.array_equal(rep.decode(arr), vec)
    with pytest.raises(ValueError, match="unknown representation"):
        CADDataModule(**shared0001, representation="nope")


def test_unreadable_vector_is_left_out_of_its_batch(shared0001, tmp_path, caplog):
    """A corrupt file in a cad_vec tree costs one item, not the batch."""
    dm = _dm(shared0001)
    dm.setup(None)
    ids = dm.split_ids["validation"][:10]
    for mid in ids:
        dest = tmp_path / "cad_vec" / f"{mid}.h5"
        write_vec(dest, read_vec(CACHE / "cad_vec" / f"{mid}.h5"))
    broken = tmp_path / "cad_vec" / f"{ids[3]}.h5"
    broken.write_bytes(b"garbage")
    bad = _dm({**shared0001, "convert_from": None}, root=str(tmp_path), batch_size=10,
              split_override={"train": ids, "validation": ids, "test": ids})
    with caplog.at_level(logging.WARNING, logger="deepcad_lit.data.dataset"):
        batches = _batches(bad.val_dataloader())
    assert len(batches) == 1 and batches[0]["id"] == ids[:3] + ids[4:]
    assert batches[0]["command"].shape == (9, M.MAX_TOTAL_LEN)
    assert any(ids[3] in r.getMessage() and str(broken) in r.getMessage() for r in caplog.records)


def test_release_download_layout(shared0001, tmp_path, split_file):
    """data.root=<the release's data folder> (cad_vec/ + train_val_test_split.json) as it is."""
    dm = _dm(shared0001)
    dm.setup(None)
    root = tmp_path / "data"
    ids = dm.split_ids["test"][:20]
    for mid in ids:
        write_vec(root / "cad_vec" / f"{mid}.h5", read_vec(CACHE / "cad_vec" / f"{mid}.h5"))
    (root / "train_val_test_split.json").write_bytes(split_file.read_bytes())
    release = CADDataModule(root=str(root), batch_size=8)
    release.setup("test")
    assert release.split_ids["test"] == ids and release.split_ids["train"] == []
    assert [i for b in release.test_dataloader() for i in b["id"]] == ids
    assert not (root / PACKED_NAME).exists()


def _compose(*overrides: str):
    from hydra import compose, initialize_config_dir
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=[f"paths.root_dir={ROOT}", *overrides])


def test_data_configs_compose_and_instantiate(shared0001, shared_data):
    from hydra.utils import instantiate
    cfg = _compose("data=shared0001", "data.batch_size=32", "seed=5")
    dm = instantiate(cfg.data)
    assert isinstance(dm, CADDataModule)
    assert dm.root == CACHE and dm.batch_size == 32 and dm.seed == 5
    assert Path(dm.split_file).resolve() == (shared_data / "deepcad" / "train_val_test_split.json").resolve()
    assert Path(dm.convert_from).resolve() == (shared_data / "deepcad" / "cad_json" / "0001").resolve()
    dm.prepare_data()
    dm.setup("fit")
    assert len(next(iter(dm.train_dataloader()))["id"]) == 32
    deepcad = _compose("task=train", "data=deepcad", "data.root=/somewhere/data").data
    assert deepcad.root == "/somewhere/data" and deepcad.batch_size == 512   # the paper's
    assert _compose("data=deepcad").data.batch_size == 64    # the main job's, for its budget
    assert deepcad.convert_from is None and deepcad.generate is None
    procedural = _compose().data          # the root config's default
    assert Path(procedural.root) == ROOT / "data" / "procedural" and procedural.generate.n > 0


def test_procedural_data_made_on_first_use(tmp_path):
    pytest.importorskip("deepcad_lit.data.procedural")
    dm = CADDataModule(root=str(tmp_path / "procedural"), batch_size=16,
                       generate={"n": 24, "seed": 0, "workers": 1})
    dm.prepare_data()
    assert (tmp_path / "procedural" / PACKED_NAME).is_file()
    dm.setup(None)
    assert type(dm.store).__name__ == "PackedStore"
    assert sum(len(v) for v in dm.split_ids.values()) > 0 and dm.split_ids["train"]
    batch = next(iter(dm.train_dataloader()))
    assert batch["command"].shape[1:] == (M.MAX_TOTAL_LEN,)
    assert batch["args"].min() >= M.PAD_VAL and batch["args"].max() < M.ARGS_DIM


def test_hyperparameters_from_hydra_load_with_weights_only(tmp_path):
    """Hydra passes ``generate`` / ``ids`` / ``split_override`` as omegaconf containers; the
    checkpoint must hold plain values, or ``torch.load(weights_only=True)`` refuses it (a
    trained run on the procedural data crashed when testing its best checkpoint)."""
    import torch
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"generate": {"n": 8, "seed": 0, "workers": None},
                            "ids": ["a", "b"], "split_override": {"train": ["a"]}})
    dm = CADDataModule(root=str(tmp_path), generate=cfg.generate, ids=cfg.ids,
                       split_override=cfg.split_override)
    path = tmp_path / "h.pt"
    torch.save({"datamodule_hyper_parameters": dict(dm.hparams)}, path)
    back = torch.load(path, weights_only=True)["datamodule_hyper_parameters"]
    assert back["generate"] == {"n": 8, "seed": 0, "workers": None}
    assert back["ids"] == ["a", "b"] and back["split_override"] == {"train": ["a"]}
