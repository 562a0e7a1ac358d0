"""benchmarks/equal_budget.py -> task=equal_budget: train for a budget, score as the tables do."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from deepcad_lit.tasks.equal_budget import (QUALITY_TARGETS, plateau_end, time_to_quality,
                                            val_curve, val_losses)
from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


def benchmark_module():
    """benchmarks/equal_budget.py as a module (its summary functions)."""
    return load_benchmark("equal_budget")


def _check_over_all(row: dict, run: Path) -> None:
    """The row's figures over all test models are task=evaluate_ae's of the same run."""
    evaluated = json.loads((run / "evaluate_ae" / "metrics.json").read_text())
    assert row["cd_median_all_x1e3"] == evaluated["cd_median_all_x1e3"]
    assert row["close_share"] == evaluated["close_share"]
    assert 0 <= row["close_share"] <= 1
    assert (row["cd_median_all_x1e3"] is None) == (2 * evaluated["invalid"]
                                                   >= evaluated["models"])


def test_one_row_from_a_tiny_budget(tmp_path):
    """A 0.2-minute training on procedural data: the benchmark's last line is the JSON row,
    the release protocol's ACC equals Lightning's test of the same checkpoint, and the
    train-set ACC is there for the train-test gap."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "equal_budget.py"), "--minutes", "0.2",
         "--data", "procedural", "--out", str(out), "data.batch_size=16",
         "model=autoencoder_tiny", "n_train_scored=16", "eval_workers=1", "logger=none",
         f"data.root={tmp_path / 'data'}", "data.generate.n=120",
         f"paths.cache_dir={tmp_path / 'cache'}"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("acc_cmd", "acc_param", "median_cd", "invalid_ratio", "steps", "minutes"):
        assert key in row, key
    assert 0 <= row["acc_cmd"] <= 1 and 0 <= row["invalid_ratio"] <= 1
    assert row["steps"] > 0 and row["minutes"] > 0
    assert abs(row["acc_cmd"] - row["lightning_test"]["acc_cmd"]) < 1e-6
    assert abs(row["acc_param"] - row["lightning_test"]["acc_param"]) < 1e-6
    assert row["strict"]["protocol"] == "strict"
    assert 0 <= row["train"]["acc_cmd"] <= 1
    assert (out / "equal_budget.json").is_file()
    assert (out / "evaluate_ae" / "metrics.json").is_file()
    assert row["precision"] in ("32-true", "bf16-mixed")      # auto, resolved
    assert row["plateau"] is None and row["plateau_end_step"] is None    # logger=none: no CSV
    _check_over_all(row, out)
    # no CSV log: the time to quality is not measured (null), which is not "never"
    assert row["time_to_quality"] is None
    assert row["minutes_to_val_acc_cmd_95"] is None and row["minutes_to_val_acc_param_80"] is None


def tiny_run(tmp_path) -> list[str]:
    """Overrides of a tiny run on 120 procedural models (made once into ``tmp_path``)."""
    return ["data.batch_size=16", "model=autoencoder_tiny", "n_train_scored=0",
            f"data.root={tmp_path / 'data'}", "data.generate.n=120",
            f"paths.cache_dir={tmp_path / 'cache'}"]


def test_plateau_end():
    """The reference is the first validation at or after step 50; the plateau ends at the
    first later one at least 10% below it; never, or no reference, is None."""
    learning = [(29, 7.1), (58, 6.40), (87, 6.38), (116, 5.77), (145, 5.761), (174, 3.0)]
    found = plateau_end(learning)
    assert (found["reference_step"], found["reference_loss"]) == (58, 6.40)
    assert (found["end_step"], found["end_loss"]) == (174, 3.0)      # 5.761 > 0.9 x 6.40
    assert found["validations"] == 6 and found["last_step"] == 174 and found["min_loss"] == 3.0
    assert plateau_end(learning, drop=0.05)["end_step"] == 116
    exactly = plateau_end([(50, 10.0), (60, 9.0)])          # 10% below, to the digit
    assert exactly["reference_step"] == 50 and exactly["end_step"] == 60
    flat = plateau_end([(29, 7.0), (58, 6.4), (87, 6.4), (116, 6.39)])
    assert flat["reference_step"] == 58 and flat["end_step"] is None
    short = plateau_end([(10, 7.0), (20, 3.0)])              # never reached step 50
    assert short["reference_step"] is None and short["end_step"] is None
    assert plateau_end([])["end_step"] is None and plateau_end([])["last_step"] is None


def test_val_losses_of_a_csv_log(tmp_path):
    """(step, val/loss) from a CSV log as Lightning's CSVLogger writes it (training rows
    without val/loss, an epoch's validation row with it), the first of a step logged twice."""
    from lightning.pytorch.loggers import CSVLogger
    logger = CSVLogger(tmp_path, name="csv", version="")
    logger.log_metrics({"train/loss_step": 7.0, "epoch": 0}, step=9)
    logger.log_metrics({"val/loss": 6.5, "val/acc_cmd": 0.3, "epoch": 0}, step=28)
    logger.log_metrics({"val/loss": 6.4, "epoch": 1}, step=57)
    logger.log_metrics({"val/loss": 6.3, "epoch": 1}, step=57)      # a resumed run's again
    logger.log_metrics({"val/loss": float("nan"), "epoch": 2}, step=86)
    logger.save()
    assert val_losses(tmp_path / "csv" / "metrics.csv") == [(28, 6.5), (57, 6.4)]


def test_time_to_quality_of_a_csv_log(tmp_path):
    """The validations of a CSV log as Lightning's CSVLogger writes them (time/minutes in the
    validation's row); each target's first validation at or above its level: its step and
    its minutes; never reached: None; a resumed run's second row of a step is not read."""
    from lightning.pytorch.loggers import CSVLogger
    logger = CSVLogger(tmp_path, name="csv", version="")
    logger.log_metrics({"train/loss_step": 7.0, "epoch": 0}, step=9)
    curve = [(19, 0.80, 0.50, 0.31), (39, 0.94, 0.79, 0.62), (59, 0.95, 0.78, 0.93),
             (79, 0.97, 0.80, 1.24), (99, 0.96, 0.85, 1.55)]
    for step, cmd, param, minutes in curve:
        logger.log_metrics({"val/acc_cmd": cmd, "val/acc_param": param, "val/loss": 1.0,
                            "time/minutes": minutes, "epoch": 0}, step=step)
        logger.log_metrics({"train/loss_step": 1.0, "epoch": 0}, step=step + 1)
    logger.log_metrics({"val/acc_cmd": 0.99, "time/minutes": 0.01}, step=39)     # resumed
    logger.save()
    points = val_curve(tmp_path / "csv" / "metrics.csv")
    assert [p["step"] for p in points] == [19, 39, 59, 79, 99]
    assert points[1] == {"step": 39, "val/acc_cmd": 0.94, "val/acc_param": 0.79,
                         "time/minutes": 0.62}
    found = time_to_quality(points)
    assert found["validations"] == found["timed_validations"] == 5
    assert (found["minutes_to_val_acc_cmd_95"]["step"],
            found["minutes_to_val_acc_cmd_95"]["minutes"]) == (59, 0.93)     # 0.95 counts
    assert (found["minutes_to_val_acc_param_80"]["step"],
            found["minutes_to_val_acc_param_80"]["minutes"]) == (79, 1.24)
    never = time_to_quality(points, (("to_99", "val/acc_cmd", 0.99),))
    assert never["to_99"]["step"] is None and never["to_99"]["minutes"] is None
    # a log whose validations carry no time (no TimeBudget): the step, but no minutes
    untimed = time_to_quality([{k: v for k, v in p.items() if k != "time/minutes"}
                               for p in points])
    assert untimed["timed_validations"] == 0
    assert untimed["minutes_to_val_acc_param_80"] == {"metric": "val/acc_param", "level": 0.8,
                                                      "step": 79, "minutes": None}
    assert [key for key, _, _ in QUALITY_TARGETS] == ["minutes_to_val_acc_cmd_95",
                                                      "minutes_to_val_acc_param_80"]


def test_seed_summary_counts_never_as_infinite():
    """Over seeds, a time to quality never reached and a median CD over all models with
    half or more invalid count as +inf: the median is null when half or more seeds have
    null; a seed whose run has no timed curve is left out (not measured)."""
    bench = benchmark_module()
    timed = {"timed_validations": 4}
    rows = [{"seed": 0, "cd_median_all_x1e3": 50.0, "close_share": 0.1, "time_to_quality": timed,
             "minutes_to_val_acc_cmd_95": 2.0, "minutes_to_val_acc_param_80": None},
            {"seed": 1, "cd_median_all_x1e3": None, "close_share": 0.3, "time_to_quality": timed,
             "minutes_to_val_acc_cmd_95": 4.0, "minutes_to_val_acc_param_80": 5.0},
            {"seed": 2, "cd_median_all_x1e3": 70.0, "close_share": 0.2, "time_to_quality": timed,
             "minutes_to_val_acc_cmd_95": None, "minutes_to_val_acc_param_80": None},
            {"seed": 3, "close_share": 0.4, "time_to_quality": None}]     # an older row
    summary = bench.summarize(rows)
    assert summary["median_close_share"] == pytest.approx(0.25)
    assert summary["median_cd_median_all_x1e3"] == 70.0              # 50, 70, inf
    assert summary["median_minutes_to_val_acc_cmd_95"] == 4.0          # 2, 4, inf
    assert summary["median_minutes_to_val_acc_param_80"] is None       # 5, inf, inf
    s = summary["stats"]["minutes_to_val_acc_param_80"]
    assert (s["min"], s["max"], s["n"], s["never"]) == (5.0, None, 1, 2)
    s = summary["stats"]["cd_median_all_x1e3"]
    assert (s["min"], s["median"], s["max"], s["n"], s["never"]) == (50.0, 70.0, None, 2, 1)
    assert bench.never_stats([]) is None
    assert bench.never_stats([1.0, 3.0])["median"] == 2.0
    assert bench.never_stats([1.0, None])["median"] is None
    assert bench._minutes(rows[0], "minutes_to_val_acc_param_80") == "never"
    assert bench._minutes(rows[3], "minutes_to_val_acc_param_80") == "-"
    assert bench._minutes(rows[0], "minutes_to_val_acc_cmd_95") == "2.00"


@pytest.mark.parametrize("args, message", [
    (["--busy", "0"], "go with --seeds"),
    (["--side-by-side"], "go with --seeds"),
    (["--seeds", "2", "+experiment=ours,ours_aug"], "one configuration"),
    (["--seeds", "2", "seed=3"], "sets seed="),
    (["--seeds", "2", "--busy", "2"], "outside 0..1"),
    (["--seeds", "2", "--side-by-side", "--busy", "1"], "one after another"),
])
def test_seed_options_refused(args, message, tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "equal_budget.py"),
                           "--out", str(tmp_path / "x"), *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "x").exists()


def _check_seed_rows(summary: dict, out: Path, k: int) -> None:
    assert [r["seed"] for r in summary["runs"]] == list(range(k)) and summary["seeds"] == k
    assert summary["failed"] == [] and summary["cpu"]
    accs = [r["acc_cmd"] for r in summary["runs"]]
    assert summary["min_acc_cmd"] == min(accs) and summary["max_acc_cmd"] == max(accs)
    s = summary["stats"]["acc_param"]
    assert s["min"] == summary["min_acc_param"] <= s["median"] == summary["median_acc_param"]
    assert s["median"] <= s["max"] and s["n"] == k
    assert summary["stats"]["steps"]["min"] > 0
    assert summary["precision"] in ("32-true", "bf16-mixed")
    assert summary["plateau_at_end"] == sum(r["plateau_end_step"] is None
                                            for r in summary["runs"])
    for r in summary["runs"]:
        run = out / f"seed_{r['seed']}"
        written = json.loads((run / "equal_budget.json").read_text())
        assert written["seed"] == r["seed"]
        # the plateau comes from the run's own CSV log, by the task's reference step
        plateau = plateau_end(val_losses(run / "csv" / "metrics.csv"), reference_step=1)
        assert written["plateau"]["validations"] == plateau["validations"] > 0
        assert written["plateau_end_step"] == plateau["end_step"] == r["plateau_end_step"]
        assert written["plateau"]["reference_step"] == plateau["reference_step"]
        # the time to quality, from the same log: every validation carries its minutes,
        # rising, within the run's training minutes
        curve = val_curve(run / "csv" / "metrics.csv")
        quality = written["time_to_quality"]
        assert quality == {**time_to_quality(curve), "log": quality["log"]}
        assert quality["timed_validations"] == quality["validations"] == len(curve) > 0
        minutes = [p["time/minutes"] for p in curve]
        assert all(a < b for a, b in zip(minutes, minutes[1:]))
        assert 0 < minutes[-1] <= written["minutes"]
        for key, _, _ in QUALITY_TARGETS:
            assert r[key] == written[key] == quality[key]["minutes"]
        _check_over_all(r, run)
    for key in ("median_minutes_to_val_acc_cmd_95", "median_minutes_to_val_acc_param_80",
                "median_cd_median_all_x1e3", "median_close_share"):
        assert key in summary
    assert summary["median_close_share"] == summary["stats"]["close_share"]["median"]


def test_seeds_side_by_side(tmp_path):
    """--seeds 2 --side-by-side: the data made once, then two one-thread runs at once (seed 0
    and 1, each in OUT/seed_<i>); the last line has each seed's row with its plateau, the
    min / median / max, the count still on the plateau, the precision and the mode."""
    out = tmp_path / "seeds"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "equal_budget.py"), "--minutes", "0.1",
         "--data", "procedural", "--out", str(out), "--seeds", "2", "--side-by-side",
         *tiny_run(tmp_path), "logger=csv", "plateau.reference_step=1"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["mode"] == "side-by-side" and summary["busy_core_seeds"] == []
    assert all(r["threads"] == 1 for r in summary["runs"])
    _check_seed_rows(summary, out, 2)
    for seed in (0, 1):
        assert (out / f"seed_{seed}.log").is_file()
        assert "eval_workers=1" in json.loads(
            (out / f"seed_{seed}" / "equal_budget.json").read_text())["overrides"]
    assert "plateau at the end:" in proc.stdout
    assert (out / "table.md").is_file()                  # task=collect of the seeds


def _hogs() -> list[int]:
    """Pids of the benchmark's busy-loop processes still alive."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if proc.name.isdigit() and b"while True: pass" in cmd:
            found.append(int(proc.name))
    return found


def test_seeds_one_after_another_with_a_busy_core(tmp_path):
    """--seeds 2 --busy 1: seed 0 alone with torch's own threads, then seed 1 while a
    busy loop holds a core (gone when the benchmark ends), which seed 1's choice of threads
    sees."""
    before = set(_hogs())
    out = tmp_path / "seeds"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "equal_budget.py"), "--minutes", "0.05",
         "--data", "procedural", "--out", str(out), "--seeds", "2", "--busy", "1",
         *tiny_run(tmp_path), "logger=csv", "plateau.reference_step=1", "eval_workers=1"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["mode"] == "sequential" and summary["busy_core_seeds"] == [1]
    assert [r["busy_core"] for r in summary["runs"]] == [False, True]
    _check_seed_rows(summary, out, 2)
    assert set(_hogs()) <= before
    # the busy seed saw the busy loop when it chose its threads (machine.choose_threads)
    busy = json.loads((out / "seed_1" / "equal_budget.json").read_text())["machine"]
    assert "busy (cpu" in busy["thread_choice"], busy["thread_choice"]
    if busy["pinned_cpus"] is not None:             # a core was free: its threads kept to it
        assert busy["threads"] <= len(busy["pinned_cpus"]) < busy["cores"]
