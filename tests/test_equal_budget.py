"""benchmarks/equal_budget.py -> task=equal_budget: train for a budget, score as the tables do."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
