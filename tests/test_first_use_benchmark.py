"""benchmarks/first_use.py: the main job's first use made piece by piece into an empty root,
timed, and what it made digested, so that two codes' roots can be compared model for model."""

from __future__ import annotations

from conftest import load_benchmark


def test_first_use_makes_the_pieces_and_the_same_root_twice(tmp_path):
    B = load_benchmark("first_use")
    runs, made = [], []
    for name in ("a", "b"):
        root = tmp_path / name
        run = B.first_use(root, n=12, pool=80, workers=1)
        runs.append(run)
        made.append(B.made(root, run["pool_path"]))
        assert (root / "vectors.h5").is_file() and len(list(root.rglob("*.json"))) >= 12
    assert all(run[p] > 0 for run in runs for p in B.PIECES)
    assert runs[0]["pool_report"]["made"] == 80 and runs[0]["dataset_report"]["written"] == 12
    assert made[0] == made[1]                        # a seed's first use is one set of files
    assert len(set(made[0].values())) == 3           # three digests of three things
