"""``data=fusion360`` and ``task=evaluate_ae data=fusion360`` (the paper's Table 4 test) on the
Fusion 360 Gallery files of ../shared/data/fusion360: every file that converts is in the
test split; the ground truth's points come from the unquantised Fusion shape (its own
reader), so the ground truth as its own prediction scores at the quantisation floor; the
paper's line is printed beside ours."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from deepcad_lit.cad import CADFormatError
from deepcad_lit.cad.fusion360 import is_fusion360_file, load_cad_json, load_fusion360_json

from test_train_cli import compose_run, run_cli
from conftest import tiny_autoencoder_ckpt

PAPER = "| DeepCAD (paper, Table 4) | 97.90 | 96.45 | 0.796 | 1.62 | - | - |"  # no figures over all


def _convertible(fusion360_dir: Path) -> set[str]:
    """Stems of the files the Fusion reader converts within the format's limits."""
    out = set()
    for path in fusion360_dir.glob("*.json"):
        try:
            load_fusion360_json(path).to_vector("release")
        except CADFormatError:
            continue
        out.add(path.stem)
    return out


@pytest.fixture(scope="module")
def fusion_data(fusion360_dir, tmp_path_factory) -> tuple[list[str], list[str]]:
    """Overrides of data=fusion360 into a temporary cache, and its test ids (converted
    here, on first use, as a run would)."""
    from hydra.utils import instantiate

    cache = tmp_path_factory.mktemp("cache")
    overrides = ["data=fusion360", f"data.convert_from={fusion360_dir}",
                 f"paths.cache_dir={cache}"]
    cfg = compose_run(["task=evaluate_ae", *overrides], cache / "compose")
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    assert dm.split_ids["train"] == [] and dm.split_ids["validation"] == []
    return overrides, dm.split_ids["test"]


def test_every_convertible_file_is_in_the_test_split(fusion_data, fusion360_dir):
    _, test_ids = fusion_data
    assert {mid.split("/")[1] for mid in test_ids} == _convertible(fusion360_dir)
    assert len(test_ids) >= 5


def test_files_are_told_apart_by_content(fusion360_dir, deepcad_json_dir):
    """A Fusion file with a ``sequence`` is still read as Fusion (the DeepCAD reader would
    read it without an error, wrongly)."""
    with_sequence = fusion360_dir / "Hexagon.json"
    assert "sequence" in json.loads(with_sequence.read_text())
    assert is_fusion360_file(with_sequence)
    assert len(load_cad_json(with_sequence).extrudes) == \
        len(load_fusion360_json(with_sequence).extrudes)
    deepcad = sorted(deepcad_json_dir.glob("*.json"))[0]
    assert not is_fusion360_file(deepcad)


def test_ground_truth_as_prediction_scores_at_the_floor(fusion_data, tmp_path):
    from deepcad_lit.data.results import write_prediction
    from deepcad_lit.data.store import open_store

    overrides, test_ids = fusion_data
    cache = Path(overrides[-1].split("=", 1)[1])
    store = open_store(cache / "fusion360" / "vectors.h5")
    predictions = tmp_path / "predictions"
    for mid in test_ids:
        write_prediction(predictions, mid, store.get(mid), store.get(mid))
    run_dir = tmp_path / "run"
    proc = run_cli(["task=evaluate_ae", *overrides, f"predictions={predictions}", "workers=2",
                    "progress=false", "cache_dir=null", f"hydra.run.dir={run_dir}"],
                   timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["gt_points"] == {"json": len(test_ids)}       # from the Fusion shapes
    assert metrics["gt_invalid"] == 0 and metrics["invalid"] == 0
    assert metrics["acc_cmd"] == 1.0 and metrics["acc_param"] == 1.0
    # JSON solid against its quantised vector's: small, not 0 (a misplaced or misscaled
    # ground truth would be ~100 here)
    assert 0 < metrics["cd_median_x1e3"] < 3.0
    with open(run_dir / "per_model.csv", newline="") as f:
        assert all(0 < float(r["cd_x1e3"]) < 10 for r in csv.DictReader(f))
    table = (run_dir / "table.md").read_text().splitlines()
    assert table[2].startswith("| Ours (release protocol) | 100.00 | 100.00 | ")
    assert table[3].startswith("| Ours (strict) | 100.00 | 100.00 | ") and table[4] == PAPER
    assert PAPER in proc.stdout
    assert metrics["paper"]["cd_median_x1e3"] == 0.796


def test_evaluate_ae_from_a_checkpoint(fusion_data, tmp_path):
    """task=evaluate_ae data=fusion360 ckpt=...: reconstructs every test model, scores them,
    prints both lines (an untrained tiny network: the plumbing is what is checked)."""
    overrides, test_ids = fusion_data
    ckpt = tiny_autoencoder_ckpt(tmp_path / "tiny.ckpt")
    run_dir = tmp_path / "run"
    proc = run_cli(["task=evaluate_ae", *overrides, f"ckpt={ckpt}", "workers=2",
                    "progress=false", "cache_dir=null", f"hydra.run.dir={run_dir}"],
                   timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert len(list((run_dir / "predictions").glob("*.h5"))) == len(test_ids)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["models"] == len(test_ids) and metrics["gt_points"] == {"json": len(test_ids)}
    lines = [line for line in proc.stdout.splitlines() if line.startswith("| ")]
    assert lines[1].startswith("| Ours (release protocol) | ")
    assert lines[2].startswith("| Ours (strict) | ") and lines[3] == PAPER
