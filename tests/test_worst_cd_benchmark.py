"""benchmarks/worst_cd.py: a parameter misses as ACC_param counts a miss (a continuous level 3
or more away, a flag that differs, only on rows whose command is right), and the worst ten
are the largest CDs of the models that build."""

from __future__ import annotations

import numpy as np
from conftest import load_benchmark


def bench():
    return load_benchmark("worst_cd")


def row(cmd: int, **args) -> np.ndarray:
    r = np.full(17, -1, dtype=np.int64)
    r[0] = cmd
    names = bench().NAMES
    for name, value in args.items():
        r[1 + names.index(name)] = value
    return r


def test_a_miss_is_three_levels_or_a_flag_and_only_on_right_commands():
    B = bench()
    gt = np.stack([row(0, x=100, y=100), row(1, x=10, y=10, alpha=50, f=1), row(5, e1=128, b=0)])
    pred = np.stack([row(0, x=102, y=103), row(1, x=10, y=10, alpha=50, f=0), row(3, e1=0, b=1)])
    shares = B.miss_shares([{"gt": gt, "pred": pred}])
    assert shares["x"] == 0.0          # 2 levels off: within ACC_param's tolerance
    assert shares["y"] == 0.5          # 3 levels off on one of two rows
    assert shares["f"] == 1.0          # a flag that differs misses
    assert shares["alpha"] == 0.0
    assert shares["e1"] is None        # its only row has the wrong command: not counted
    assert shares["b"] is None


def test_worst_ten_are_the_largest_cds_of_valid_models():
    B = bench()
    gt = np.stack([row(0, x=1, y=1)])
    models = [{"id": f"m{i}", "cd": float(i), "acc_param": 1.0 - i / 100, "reason": "",
               "gt": gt, "pred": gt} for i in range(14)]
    models.append({"id": "bad", "cd": None, "acc_param": 0.5, "reason": "empty result",
                   "gt": gt, "pred": gt})
    s = B.summarise(models)
    assert [w["id"] for w in s["worst10"]] == [f"m{i}" for i in range(13, 3, -1)]
    assert s["invalid"] == [{"id": "bad", "reason": "empty result"}]
    assert s["valid"] == 14 and s["n"] == 15
    assert s["spearman_cd_vs_acc_param"] == -1.0
