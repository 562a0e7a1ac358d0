"""``select=cd``: the checkpoint a training keeps, chosen by its validation CD
(deepcad_lit.runs.selection through task=train); the ranking, the options, a bad candidate,
and toy trainings on procedural models (a few real steps, generated data)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from deepcad_lit.cad import UsageError
from deepcad_lit.runs import selection
from deepcad_lit.tasks import train
from deepcad_lit.tasks.main import autoencoder_stage_cfg

from test_train_cli import compose_run, make_procedural, tiny_run


# --- the ranking -------------------------------------------------------------------------

def _c(name, cd_all=None, cd=None, monitor=0.5, failed=None):
    return {"path": name, "cd_median_all_x1e3": cd_all, "cd_median_x1e3": cd,
            "monitor_value": monitor, "failed": failed}


def _order(scored):
    return [c["path"] for c in selection.rank_candidates(scored)]


def test_ranking_by_cd_over_all_then_the_release_median():
    # the lowest median over all first; None (half or more invalid) and inf as infinite
    assert _order([_c("a", 3.0, 1.0), _c("b", 2.0, 2.0), _c("c", None, 0.1),
                   _c("d", math.inf, 0.2)]) == ["b", "a", "c", "d"]
    # a tie over all: the release's median over the valid models breaks it, None last
    assert _order([_c("a", 2.0, 1.5), _c("b", 2.0, 1.2), _c("c", 2.0, None)]) == ["b", "a", "c"]
    # no CD at all: the release's median still ranks them, then the monitor (higher first)
    assert _order([_c("a", None, None, 0.9), _c("b", None, 4.0, 0.1),
                   _c("c", None, None, 0.95)]) == ["b", "c", "a"]
    # a failed candidate ranks last whatever its figures; a whole tie keeps the given order
    assert _order([_c("bad", 0.1, 0.1, 1.0, failed="could not be scored"),
                   _c("x", 5.0, 5.0), _c("y", 5.0, 5.0)]) == ["x", "y", "bad"]
    assert _order([_c("n", None, None, None), _c("m", None, None, 0.2)]) == ["m", "n"]


def test_select_options_and_a_clear_error_naming_the_key(tmp_path):
    from omegaconf import OmegaConf
    assert selection.select_options(OmegaConf.create({})) == selection.Selection("acc_param",
                                                                                 5, 100)
    got = selection.select_options(OmegaConf.create({"select": "cd", "select_top_k": 2,
                                                     "select_n": None}))
    assert got == selection.Selection("cd", 2, None)
    # task=train refuses a bad value before it builds anything, naming the key
    with pytest.raises(UsageError, match=r"select='best' is not a way") as err:
        train.run(compose_run(["task=train", "select=best"], tmp_path / "run"))
    assert "select=acc_param" in str(err.value) and "select=cd" in str(err.value)
    assert not (tmp_path / "run" / "checkpoints").exists()
    for bad, key in ((["select_top_k=0"], "select_top_k=0"),
                     (["select_top_k=1.5"], "select_top_k=1.5"),
                     (["select_n=many"], "select_n='many'")):
        cfg = compose_run(["task=train", "select=cd", *bad], tmp_path / "run")
        with pytest.raises(UsageError, match=key):
            selection.select_options(cfg)
    # the key reaches task=equal_budget's training (benchmarks/equal_budget.py ... select=cd)
    cfg = compose_run(["task=equal_budget", "select=cd", "select_top_k=3"], tmp_path / "eb")
    stage = autoencoder_stage_cfg(cfg, tmp_path / "eb", 1.0, test=True)
    assert selection.select_options(stage) == selection.Selection("cd", 3, 100)


def test_a_bad_candidate_is_reported_not_raised(tmp_path):
    bad = tmp_path / "epoch_0003.ckpt"
    bad.write_bytes(b"not a checkpoint")
    got = selection.score_candidate(None, str(bad), 0.7, tmp_path / "out", 10)
    assert got["failed"].startswith("could not be scored") and got["path"] == str(bad)
    assert got["monitor_value"] == 0.7 and got["cd_median_all_x1e3"] is None


# --- through task=train --------------------------------------------------------------------

@pytest.fixture(scope="module")
def procedural20(tmp_path_factory) -> Path:
    return make_procedural(tmp_path_factory.mktemp("procedural20"), 20)


def _toy(root: Path, out: Path, *extra: str):
    cfg = compose_run([*tiny_run(root), "logger=none", "callbacks.rich_progress_bar=null",
                       "eval_workers=0", f"paths.cache_dir={out / 'cache'}", *extra], out)
    return cfg


def test_toy_train_selects_the_lowest_validation_cd(procedural20, tmp_path):
    """Two models in every split, memorised in a few dozen steps (their solids build): the
    two kept checkpoints are scored on the validation split and the one with the lowest
    median CD over all its models is tested and written as best_checkpoint."""
    from omegaconf import open_dict
    out = tmp_path / "run"
    cfg = _toy(procedural20, out, "select=cd", "select_top_k=2", "trainer.max_epochs=30",
               "trainer.check_val_every_n_epoch=6", "data.batch_size=2",
               "model.optimizer.lr=1e-2")
    ids = json.loads((procedural20 / "train_val_test_split.json").read_text())["train"][:2]
    with open_dict(cfg):
        cfg.data.split_override = {"train": ids, "validation": ids, "test": ids}
    train.run(cfg)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["selected_by"] == "cd"
    found = metrics["selection"]["candidates"]
    assert len(found) == 2 and metrics["selection"]["select_top_k"] == 2
    for c in found:
        assert Path(c["path"]).parent == out / "checkpoints"
        assert isinstance(c["epoch"], int) and isinstance(c["step"], int)
        assert c["monitor"] == "val/acc_param" and 0 <= c["monitor_value"] <= 1
        assert c["models"] == 2 and 0 <= c["invalid_ratio"] <= 1
        assert (out / "select" / Path(c["path"]).stem / "metrics.json").is_file()
        scored = json.loads((out / "select" / Path(c["path"]).stem / "metrics.json").read_text())
        assert scored["split"] == "validation"
        assert scored["cd_median_all_x1e3"] == c["cd_median_all_x1e3"]
    assert any(c["failed"] is None for c in found)
    assert metrics["best_checkpoint"] in {c["path"] for c in found}

    def over_all(c):
        return math.inf if c["cd_median_all_x1e3"] is None else c["cd_median_all_x1e3"]
    lowest = min(over_all(c) for c in found)
    (chosen,) = [c for c in found if c["path"] == metrics["best_checkpoint"]]
    assert over_all(chosen) == lowest and chosen["rank"] == 0
    assert 0 <= metrics["metrics"]["test/acc_cmd"] <= 1        # the selected one was tested
    # the callback kept two checkpoints besides last.ckpt
    kept = sorted(p.name for p in (out / "checkpoints").glob("epoch_*.ckpt"))
    assert len(kept) == 2 and (out / "checkpoints" / "last.ckpt").is_file()


def test_the_selected_checkpoint_is_the_tested_one_and_a_resume_still_works(
        procedural20, tmp_path, monkeypatch):
    """The scorer says the monitor's best is the worse and a third is broken: the other one
    is tested and written; last.ckpt resumes the run with select=cd as before."""
    out = tmp_path / "run"
    seen = []

    def fake_score(cfg, ckpt, monitor_value, out_dir, n, monitor="val/acc_param"):
        seen.append((ckpt, n))
        rank = len(seen)
        return {"path": ckpt, "epoch": None, "step": None, "monitor": monitor,
                "monitor_value": monitor_value, "models": n, "invalid_ratio": 0.0,
                "cd_median_all_x1e3": 10.0 / rank, "cd_median_x1e3": 1.0,
                "failed": None if rank < 3 else "could not be scored (a test)"}

    monkeypatch.setattr(selection, "score_candidate", fake_score)
    small = ("data.max_train=8", "data.batch_size=8")          # one step an epoch
    cfg = _toy(procedural20, out, "select=cd", "select_top_k=3", "select_n=7",
               "trainer.max_epochs=3", *small)
    result = train.run(cfg)
    assert [n for _, n in seen] == [7, 7, 7]
    monitor_best = seen[0][0]                      # scored in the monitor's order
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["best_checkpoint"] == result["best_checkpoint"] == seen[1][0] != monitor_best
    assert metrics["selected_by"] == "cd"
    assert [c["path"] for c in metrics["selection"]["candidates"]] == [seen[1][0], seen[0][0],
                                                                       seen[2][0]]
    # resume from last.ckpt, still keeping the top 3
    seen.clear()
    again = train.run(_toy(procedural20, tmp_path / "resumed", "select=cd", "select_top_k=3",
                           "trainer.max_epochs=4", *small,
                           f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}"))
    assert again["epochs"] == 4 and len(seen) >= 1 and again["selected_by"] == "cd"


def test_reconstruct_reads_the_split_asked_for(procedural20, tmp_path):
    """split=validation (what select=cd scores): one result file per validation model, none
    of the test split's; a split it does not read is refused, naming the key."""
    import torch

    from deepcad_lit.data.datamodule import CADDataModule
    from deepcad_lit.data.results import prediction_filename
    from deepcad_lit.lit.autoencoder import CADAutoencoder
    from deepcad_lit.models.autoencoder import CADTransformer
    from deepcad_lit.tasks.reconstruct import reconstruct

    torch.manual_seed(0)
    model = CADAutoencoder(CADTransformer(d_model=32, n_heads=2, n_layers_enc=1,
                                          n_layers_dec=1, dim_ff=32, d_z=16, arg_embed_dim=8))
    split = json.loads((procedural20 / "train_val_test_split.json").read_text())
    for name in ("validation", "test"):
        dm = CADDataModule(root=str(procedural20), batch_size=4)
        out = tmp_path / name
        report = reconstruct(model, dm, out, progress=False, split=name)
        assert report["split"] == name
        assert sorted(p.name for p in out.glob("*.h5")) == sorted(
            prediction_filename(i) for i in split[name])
    assert set(split["validation"]).isdisjoint(split["test"])
    with pytest.raises(UsageError, match="split='train'"):
        reconstruct(model, CADDataModule(root=str(procedural20), batch_size=4),
                    tmp_path / "train", progress=False, split="train")


def test_equal_budget_scores_the_monitors_best_beside_the_selected(tmp_path, monkeypatch):
    """With select=cd, task=equal_budget also tests the checkpoint the monitor would have kept
    (the candidate first by its monitored value) into evaluate_ae_monitor/, so the selection's
    gain is paired on one training; where the selection kept that one, it is not scored
    twice; the benchmark summarises both over seeds."""
    from omegaconf import OmegaConf

    from deepcad_lit.tasks import equal_budget, evaluate_ae
    from conftest import load_benchmark

    scored = []

    def fake_run(cfg):
        scored.append((cfg.ckpt, Path(cfg.paths.output_dir).name))
        return {"acc_cmd": 0.9, "acc_param": 0.7, "cd_median_x1e3": 5.0, "cd_mean_x1e3": 9.0,
                "invalid_ratio": 0.1, "cd_median_all_x1e3": 6.0, "close_share": 0.5,
                "protocol": "release"}

    monkeypatch.setattr(evaluate_ae, "run", fake_run)
    cfg = OmegaConf.create({"paths": {"output_dir": str(tmp_path)}, "method": None})
    monkeypatch.setattr(equal_budget, "evaluate_cfg", lambda c, out, ckpt: OmegaConf.create(
        {"ckpt": ckpt, "paths": {"output_dir": str(out)}}))
    selection_record = {"candidates": [{"path": "b.ckpt", "rank_in": 1, "rank": 0},
                                       {"path": "a.ckpt", "rank_in": 0, "rank": 1}]}
    selected = {"acc_cmd": 0.95, "acc_param": 0.8, "median_cd": 0.004, "invalid_ratio": 0.05,
                "cd_median_all_x1e3": 4.5, "close_share": 0.6}
    row = equal_budget.monitor_best_row(cfg, tmp_path, selection_record, "b.ckpt", selected)
    assert scored == [("a.ckpt", "evaluate_ae_monitor")]
    assert row["checkpoint"] == "a.ckpt" and row["same_as_selected"] is False
    assert row["acc_param"] == 0.7 and row["median_cd"] == 0.005
    assert row["cd_median_all_x1e3"] == 6.0

    scored.clear()               # the selection kept the monitor's best: its row, not rescored
    same = equal_budget.monitor_best_row(cfg, tmp_path, selection_record, "a.ckpt", selected)
    assert scored == [] and same["same_as_selected"] is True and same["acc_param"] == 0.8
    assert equal_budget.monitor_best_row(cfg, tmp_path, None, "a.ckpt", selected) is None

    bench = load_benchmark("equal_budget")
    rows = [{"acc_cmd": 0.95, "acc_param": 0.8, "cd_median_all_x1e3": 4.5,
             "monitor_best": row}, {"acc_cmd": 0.9, "acc_param": 0.75,
                                    "cd_median_all_x1e3": 5.0, "monitor_best": same}]
    stats = bench.summarize(rows)["stats"]
    assert stats["monitor_acc_param"]["min"] == 0.7 and stats["monitor_acc_param"]["n"] == 2
    assert stats["monitor_cd_median_all_x1e3"]["median"] is not None
