"""benchmarks/equal_budget.py -> task=equal_budget: train for a budget, score as the tables do."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from deepcad_lit.tasks.equal_budget import plateau_end, val_losses

ROOT = Path(__file__).resolve().parents[1]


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
