"""Kill and resume through the real CLI: a training run killed with SIGKILL goes on from its
last checkpoint, by rerunning it in the same run folder and with ``ckpt_path=last`` from a
new one; the step counter and the CSV log continue where the checkpoint left them.

Data: the project's procedural generator (no ../shared needed). The tiny model trains 16
models in batches of 4 (4 steps an epoch) for 6 epochs, checkpointing every 3 steps (a
test override, the defaults stay), so kills land mid-epoch."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from test_train_cli import cli, cli_env, procedural_root, tiny_run  # noqa: F401 (fixture)

EPOCHS, STEPS_PER_EPOCH = 6, 4
TOTAL = EPOCHS * STEPS_PER_EPOCH


def _args(data_root: Path, log_dir: Path) -> list[str]:
    return [*tiny_run(data_root), "data.max_train=16", "data.max_val=3",
            f"trainer.max_epochs={EPOCHS}", "trainer.log_every_n_steps=1", "test=false",
            "logger=csv", "logger.csv.flush_logs_every_n_steps=1",
            "+callbacks.model_checkpoint.every_n_train_steps=3",
            "callbacks.model_checkpoint.every_n_epochs=null", f"paths.log_dir={log_dir}"]


def _step(ckpt: Path) -> int | None:
    """The checkpoint's global step; None while it is absent or half written."""
    try:
        return int(torch.load(ckpt, map_location="cpu", weights_only=True)["global_step"])
    except Exception:        # noqa: BLE001 -- not there yet, or being written
        return None


def kill_when(args: list[str], ckpt: Path, after_step: int, timeout: float = 300) -> int:
    """Start the CLI, SIGKILL it once ``ckpt`` holds a step > ``after_step``; the step of
    ``ckpt`` after the kill."""
    proc = subprocess.Popen([sys.executable, "-m", "deepcad_lit", *args], env=cli_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    try:
        while True:
            assert proc.poll() is None, f"the run ended before the kill: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "no checkpoint in time"
            step = _step(ckpt)
            if step is not None and step > after_step:
                break
            time.sleep(0.05)
        time.sleep(0.2)   # the CSV row of the checkpoint's last step is written just after it
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    step = _step(ckpt)
    assert step is not None, "the kill left no readable checkpoint"
    return step


def _csv_steps(path: Path, column: str) -> dict[int, str]:
    """{step: value} of the rows of ``path`` that have ``column``; each step once."""
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get(column)]
    steps = [int(r["step"]) for r in rows]
    assert len(steps) == len(set(steps)), f"a step logged twice in {path}"
    return {int(r["step"]): r[column] for r in rows}


def test_killed_run_resumes_in_its_folder_then_with_ckpt_path_last(procedural_root, tmp_path):
    log_dir = tmp_path / "logs"
    run_a = log_dir / "train" / "runs" / "A"
    args = _args(procedural_root, log_dir)
    last_a = run_a / "checkpoints" / "last.ckpt"

    # 1. killed mid-run, after its first checkpoint
    k1 = kill_when([*args, f"hydra.run.dir={run_a}"], last_a, 0)
    assert 0 < k1 < TOTAL
    first = _csv_steps(run_a / "csv" / "metrics.csv", "train/loss_step")

    # 2. the same command in the same folder resumes from its own last.ckpt; killed again
    k2 = kill_when([*args, f"hydra.run.dir={run_a}"], last_a, k1)
    assert k1 < k2 < TOTAL
    again = _csv_steps(run_a / "csv" / "metrics.csv", "train/loss_step")
    assert set(range(k2)) <= set(again), "the rerun lost the first run's rows"
    assert all(again[s] == first[s] for s in range(k1)), "carried rows changed"

    # 3. ckpt_path=last from a new run folder: the newest last.ckpt of the task's runs
    proc = cli([*args, "ckpt_path=last"])
    out = proc.stdout + proc.stderr
    assert f"ckpt_path=last: resuming from {last_a}" in out
    runs = [p for p in (log_dir / "train" / "runs").iterdir() if p.name != "A"]
    assert len(runs) == 1
    run_c = runs[0]
    final = torch.load(run_c / "checkpoints" / "last.ckpt", map_location="cpu",
                       weights_only=True)
    assert final["global_step"] == TOTAL > k2
    metrics = json.loads((run_c / "metrics.json").read_text())
    assert metrics["global_step"] == TOTAL and metrics["epochs"] == EPOCHS
    # the CSV log continues the numbering: every step once, the killed runs' rows before
    # the checkpoint carried as they were, the rest logged by this run
    steps = _csv_steps(run_c / "csv" / "metrics.csv", "train/loss_step")
    assert sorted(steps) == list(range(TOTAL))
    assert all(steps[s] == again[s] for s in range(k2))
    # and no line twice on the console, no advertisement
    assert "Tip:" not in out
    lines = [line for line in proc.stdout.splitlines() if line.startswith("[")]
    assert len(lines) == len(set(lines)) > 0
