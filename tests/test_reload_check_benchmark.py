"""benchmarks/reload_check.py: the comparison of two prediction folders and the fresh
process's command (the fresh process itself is the task=reconstruct CLI, tested elsewhere)."""

from __future__ import annotations

import json

import numpy as np
from conftest import load_benchmark

from deepcad_lit.cad import macro as M
from deepcad_lit.data.results import write_prediction


def _vec(level: int) -> np.ndarray:
    rows = [[M.SOL_IDX] + [-1] * M.N_ARGS, [M.CIRCLE_IDX, level, level] + [-1] * 14]
    return M.pad_vector(np.array(rows))


def test_compare_counts_same_differing_and_missing_models(tmp_path):
    rc = load_benchmark("reload_check")
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    for mid, level in (("0001_a", 10), ("0001_b", 20), ("0001_c", 30)):
        write_prediction(theirs, mid, _vec(level), _vec(level))
    write_prediction(ours, "0001_a", _vec(10), _vec(10))
    write_prediction(ours, "0001_b", _vec(21), _vec(20))          # one level apart
    assert rc.compare(ours, theirs) == {"models": 3, "same": 1, "differ": 1, "missing": 1}
    assert rc.compare(tmp_path / "none", theirs)["missing"] == 3


def test_the_reload_passes_the_runs_data_and_experiment_only(tmp_path):
    rc = load_benchmark("reload_check")
    row = {"best_checkpoint": "/r/checkpoints/epoch_0001.ckpt",
           "overrides": ["task=equal_budget", "data=shared0001", "budget=10", "seed=1",
                         "+experiment=ablation_rel", "data.mix.share=0.5",
                         "hydra/launcher=basic"]}
    cmd = rc.reload_command(row, tmp_path / "x" / "predictions")
    assert cmd[1:4] == ["-m", "deepcad_lit", "task=reconstruct"]
    assert "ckpt=/r/checkpoints/epoch_0001.ckpt" in cmd
    assert cmd[-3:] == ["data=shared0001", "+experiment=ablation_rel", "data.mix.share=0.5"]
    assert not any(o.startswith(("seed=", "budget=", "hydra/launcher")) for o in cmd)
    assert json.dumps(cmd)                                       # plain strings
