"""The run's CSV log across stages written by different processes (what ``ddp_spawn`` does:
each stage's processes start from a pickled copy of the main process's logger), and the time
budget's agreement between the processes of a distributed fit."""

from __future__ import annotations

import csv
import pickle
from types import SimpleNamespace

from deepcad_lit.lit.callbacks import TimeBudget
from deepcad_lit.lit.loggers import RunCSVLogger, RunCSVWriter


def read_rows(path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def test_a_stage_in_a_new_process_extends_the_header_the_file_has(tmp_path):
    """The main process makes the writer (its hyperparameters); the fit's process, a copy,
    writes train and val columns; the test's process, another copy of the main process's
    writer (which saw none of them), writes test columns, then more train columns: one file
    with every column and every row."""
    logger = RunCSVLogger(tmp_path, name="csv", version="")
    logger.log_hyperparams({"seed": 0})
    assert isinstance(logger.experiment, RunCSVWriter)
    snapshot = pickle.dumps(logger)                  # what ddp_spawn hands each stage

    fit = pickle.loads(snapshot)
    fit.log_metrics({"train/loss": 2.5}, step=0)
    fit.log_metrics({"val/loss": 2.0, "val/acc_cmd": 0.5}, step=1)
    fit.save()
    fit.log_metrics({"train/loss": 1.5}, step=2)
    fit.finalize("success")

    test = pickle.loads(snapshot)
    assert test.experiment.metrics_keys == []        # it never saw the fit's columns
    test.log_metrics({"test/acc_cmd": 0.75, "test/acc_param": 0.25}, step=2)
    test.save()
    test.log_metrics({"train/extra": 1.0, "test/acc_cmd": 0.8}, step=3)
    test.save()

    header, rows = read_rows(tmp_path / "csv" / "metrics.csv")
    assert header == sorted(["step", "train/loss", "val/loss", "val/acc_cmd", "test/acc_cmd",
                             "test/acc_param", "train/extra"])
    assert [r["step"] for r in rows] == ["0", "1", "2", "2", "3"]
    assert rows[1]["val/acc_cmd"] == "0.5" and rows[1]["test/acc_cmd"] == ""
    assert rows[3]["test/acc_param"] == "0.25" and rows[3]["val/loss"] == ""
    assert rows[4]["train/extra"] == "1.0"
    assert (tmp_path / "csv" / "hparams.yaml").is_file()


def test_same_process_appends_without_rewriting(tmp_path):
    logger = RunCSVLogger(tmp_path, name="csv", version="")
    logger.log_metrics({"a": 1.0}, step=0)
    logger.save()
    logger.log_metrics({"a": 2.0}, step=1)
    logger.save()
    header, rows = read_rows(tmp_path / "csv" / "metrics.csv")
    assert header == ["a", "step"] and [r["a"] for r in rows] == ["1.0", "2.0"]


class _Strategy:
    """A distributed strategy's broadcast as seen by a process of rank > 0: the value of
    global rank 0."""

    def __init__(self, rank0_value):
        self.rank0_value, self.calls = rank0_value, 0

    def broadcast(self, value):
        self.calls += 1
        return self.rank0_value


def test_time_budget_stops_every_process_at_rank_zeros_step():
    """The budget is spent on this process's clock but not on rank 0's: it goes on (and it
    stops when rank 0 says so, whatever its own clock)."""
    budget = TimeBudget(minutes=1.0)
    budget.on_train_start(SimpleNamespace(lr_scheduler_configs=[1], optimizers=[]), None)
    budget.elapsed_before = 120.0                     # this process: over its budget
    trainer = SimpleNamespace(world_size=2, should_stop=False, global_step=5,
                              strategy=_Strategy(False))
    budget.on_train_batch_end(trainer, None, None, None, 0)
    assert not trainer.should_stop and trainer.strategy.calls == 1
    budget.elapsed_before = 0.0                       # within its budget; rank 0 is not
    trainer.strategy = _Strategy(True)
    budget.on_train_batch_end(trainer, None, None, None, 0)
    assert trainer.should_stop


def test_time_budget_shapes_the_rate_by_rank_zeros_clock():
    budget = TimeBudget(minutes=1.0, warmup=0.5, final=0.0)
    group = {"lr": 1.0}
    optimizer = SimpleNamespace(param_groups=[group])
    budget.on_train_start(SimpleNamespace(lr_scheduler_configs=[], optimizers=[optimizer]),
                          None)
    trainer = SimpleNamespace(world_size=2, global_step=0, optimizers=[optimizer],
                              strategy=_Strategy(0.25))            # rank 0: a quarter spent
    budget.on_train_batch_start(trainer, None, None, 0)
    assert group["lr"] == 0.5                                      # half way up its warm-up
    single = SimpleNamespace(world_size=1, global_step=0, optimizers=[optimizer],
                             strategy=None)              # one process: no broadcast to call
    budget.on_train_batch_start(single, None, None, 0)
    assert group["lr"] < 0.1
