"""``task=evaluate_ae`` / ``task=evaluate_gen`` through the CLI, on predictions made from real
vectors: the ground truth as its own prediction scores ACC 100 % and a Chamfer distance at
the quantisation floor, a broken prediction is counted invalid, a set against itself has
COV 100 %, MMD ~0 and JSD 0.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.cad import macro as M, read_vec, write_vec
from conftest import tiny_autoencoder_ckpt

ROOT = Path(__file__).resolve().parents[1]
N_MODELS = 6          # real models per run: enough for a median, few enough for ~1 min in all
GEN_POINTS = 500      # points per cloud in the generation tests (the pairwise CD is quadratic)


def _cli(*overrides: str, run_dir: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "DEEPCAD_ROOT": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "deepcad_lit", *overrides, f"hydra.run.dir={run_dir}",
         "workers=2", "progress=false"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def models(reference_dir):
    """(id, release vector, JSON file) of the first N_MODELS reference models."""
    out = []
    for vec_file in sorted((reference_dir / "cad_vec").glob("*.h5"))[:N_MODELS]:
        stem = vec_file.stem
        out.append((f"{stem[:4]}/{stem}", read_vec(vec_file),
                    reference_dir / "cad_json" / f"{stem}.json"))
    assert len(out) == N_MODELS
    return out


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """One cloud cache for the module: later runs reuse the clouds of earlier ones."""
    return tmp_path_factory.mktemp("clouds")


def _degenerate(vec: np.ndarray) -> np.ndarray:
    """The same commands with every extent at level 128 (zero): no solid can be made."""
    bad = vec.copy()
    ext = bad[:, 0] == M.EXT_IDX
    bad[ext, M.COL["e1"]] = M.ARGS_DIM // 2
    bad[ext, M.COL["e2"]] = M.ARGS_DIM // 2
    bad[ext, M.COL["u"]] = M.ONE_SIDED
    return bad


@pytest.fixture(scope="module")
def predictions(models, tmp_path_factory):
    """Result files: the ground truth as prediction, except the last model's (degenerate)."""
    from deepcad_lit.data.results import write_prediction
    folder = tmp_path_factory.mktemp("predictions")
    for k, (mid, vec, _) in enumerate(models):
        write_prediction(folder, mid, _degenerate(vec) if k == len(models) - 1 else vec, vec)
    return folder


@pytest.fixture(scope="module")
def json_run(predictions, reference_dir, cache_dir, tmp_path_factory):
    """task=evaluate_ae on the predictions, ground truth from the JSON: (run dir, process)."""
    run_dir = tmp_path_factory.mktemp("json_run")
    proc = _cli("task=evaluate_ae", f"predictions={predictions}",
                f"gt_json={reference_dir / 'cad_json'}", f"cache_dir={cache_dir}",
                "method=GT", run_dir=run_dir)
    return run_dir, proc


def test_evaluate_ae_gt_as_prediction(models, json_run):
    run_dir, proc = json_run
    metrics = json.loads((run_dir / "metrics.json").read_text())
    with open(run_dir / "per_model.csv", newline="") as f:
        rows = {r["id"]: r for r in csv.DictReader(f)}
    assert metrics["models"] == N_MODELS == len(rows)
    assert metrics["gt_points"] == {"json": N_MODELS}          # all from the unquantised JSON
    assert metrics["gt_invalid"] == 0
    broken = models[-1][0]
    # the broken prediction: its commands are right, its solid cannot be made
    assert rows[broken]["valid"] == "False"
    assert rows[broken]["reason"].startswith("degenerate extrusion")
    assert float(rows[broken]["acc_cmd"]) == 1.0 and float(rows[broken]["acc_param"]) < 1.0
    assert metrics["invalid"] == 1 and metrics["invalid_ratio"] == pytest.approx(1 / N_MODELS)
    for mid, _, _ in models[:-1]:
        assert rows[mid]["valid"] == "True"
        assert float(rows[mid]["acc_cmd"]) == 1.0 and float(rows[mid]["acc_param"]) == 1.0
        # the quantisation floor: small, but not 0 (JSON solid against the quantised one)
        assert 0 < float(rows[mid]["cd_x1e3"]) < 5.0
    assert metrics["acc_cmd"] == 1.0
    assert metrics["cd_models"] == N_MODELS - 1
    assert 0 < metrics["cd_median_x1e3"] < 3.0
    table = (run_dir / "table.md").read_text().splitlines()
    line = table[2]                                    # the headline: the release's protocol
    assert metrics["protocol"] == "release"
    assert line.startswith("| GT (release protocol) | 100.00 | ")
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[4] == f"{100 / N_MODELS:.2f}"                  # invalid %
    # over all models, the broken one as infinite: the median of the 5 CDs and +inf
    cds = [float(rows[mid]["cd_x1e3"]) for mid, _, _ in models[:-1]]
    assert metrics["cd_median_all_x1e3"] == pytest.approx(float(np.median(cds + [np.inf])))
    assert metrics["cd_median_all_x1e3"] > metrics["cd_median_x1e3"]
    assert cells[5] == f"{metrics['cd_median_all_x1e3']:.3f}"
    # every valid one is close (the quantisation floor is below 20 x 10^-3), the broken not
    assert metrics["close"] == N_MODELS - 1 and metrics["close_cd_x1e3"] == pytest.approx(20)
    assert metrics["close_share"] == pytest.approx((N_MODELS - 1) / N_MODELS)
    assert cells[6] == f"{100 * (N_MODELS - 1) / N_MODELS:.2f}"
    assert rows[broken]["close"] == "False"
    assert all(rows[mid]["close"] == "True" for mid, _, _ in models[:-1])
    assert line in proc.stdout
    # the strict reading beside it, labelled: the same figures for predictions that end in
    # their EOS with nothing after it
    assert table[3] == line.replace("(release protocol)", "(strict)") and table[3] in proc.stdout
    assert metrics["protocols"]["strict"]["invalid"] == 1
    assert "models/s" in proc.stdout + proc.stderr


def test_evaluate_ae_gt_points_from_vectors_and_the_cache(json_run, predictions, cache_dir):
    """gt_points=vec (in process, the CLI's engine): the prediction's and the ground truth's
    cloud are one cloud (same vector, same seed), so CD is ~0; the clouds come from the JSON
    run's cache."""
    from deepcad_lit.data.results import load_predictions
    from deepcad_lit.tasks.evaluate_ae import evaluate_predictions

    preds, unreadable = load_predictions(predictions)
    assert not unreadable
    s = evaluate_predictions(preds, gt_points="vec", workers=2, cache_dir=cache_dir)["summary"]
    assert s["gt_points"] == {"vec": N_MODELS}
    assert s["cd_models"] == N_MODELS - 1 and s["invalid"] == 1
    assert s["cd_mean_x1e3"] < 1e-3          # float32 nearest neighbours: ~1e-8, not 0
    # every cloud but the broken model's ground truth (never sampled from its vector before)
    # was made by the JSON run: the perfect predictions' (= their ground truths', one key)
    # and the broken prediction's cached verdict
    assert s["clouds"] == 2 * N_MODELS
    assert s["clouds_cached"] == 2 * N_MODELS - 1


@pytest.fixture(scope="module")
def data_root(models, tmp_path_factory):
    """A data folder of the models (cad_vec/ tree), all of them in the test split."""
    root = tmp_path_factory.mktemp("data")
    for mid, vec, _ in models:
        write_vec(root / "cad_vec" / f"{mid}.h5", vec)
    (root / "train_val_test_split.json").write_text(
        json.dumps({"train": [], "validation": [], "test": [mid for mid, _, _ in models]}))
    return root


def test_percent_is_the_tables_and_the_reports_format():
    """One formatter for every percentage of evaluate_ae's table and the main job's report."""
    from deepcad_lit.tasks import main
    from deepcad_lit.runs.tables import percent, table_line
    assert main.percent is percent
    assert (percent(0.12345), percent(1.0), percent(0.0), percent(None)) == ("12.35", "100.00",
                                                                              "0.00", "-")
    assert percent(0.12345, digits=1) == "12.3" and percent(0.5, digits=0) == "50"
    line = table_line("m", {"acc_cmd": 0.9936, "acc_param": 0.9747, "cd_median_x1e3": 0.787,
                            "invalid_ratio": None})
    assert line == "| m | 99.36 | 97.47 | 0.787 | - | - | - |"      # no figures over all
    line = table_line("m", {"acc_cmd": 0.5, "acc_param": 0.25, "cd_median_x1e3": 12.3456,
                            "invalid_ratio": 0.3, "cd_median_all_x1e3": 45.6789,
                            "close_share": 0.13})
    assert line == "| m | 50.00 | 25.00 | 12.346 | 30.00 | 45.679 | 13.00 |"


def test_reconstruct_writes_one_result_file_per_test_model(models, data_root, tmp_path):
    """An (untrained) network through reconstruct(): the release's layout, resumable."""
    import torch

    from deepcad_lit.data.datamodule import CADDataModule
    from deepcad_lit.lit.autoencoder import CADAutoencoder
    from deepcad_lit.models.autoencoder import CADTransformer
    from deepcad_lit.data.results import read_prediction
    from deepcad_lit.tasks.reconstruct import reconstruct

    torch.manual_seed(0)
    model = CADAutoencoder(CADTransformer(d_model=32, n_heads=2, n_layers_enc=1,
                                          n_layers_dec=1, dim_ff=32, d_z=16, arg_embed_dim=8))
    dm = CADDataModule(root=str(data_root), batch_size=4)
    out = tmp_path / "predictions"
    report = reconstruct(model, dm, out, progress=False)
    assert (report["written"], report["skipped"]) == (N_MODELS, 0)
    files = sorted(out.glob("*.h5"))
    assert [f.name for f in files] == sorted(f"{mid.replace('/', '_')}.h5" for mid, _, _ in models)
    for mid, vec, _ in models:
        pred = read_prediction(out / f"{mid.replace('/', '_')}.h5")
        assert pred.id == mid
        np.testing.assert_array_equal(pred.gt_vec, vec)        # the stored vector, unpadded
        # the decoder's raw rows, all of them (the release's test.py keeps the rows after
        # the prediction's own EOS: the release protocol scores them)
        assert pred.out_vec.shape == (M.MAX_TOTAL_LEN, M.N_COLS)
        assert pred.attrs["out_rows"] == "raw" and pred.decode == "argmax"
        assert not pred.cut_at_own_eos
    again = reconstruct(model, dm, out, progress=False)
    assert (again["written"], again["skipped"]) == (0, N_MODELS)


def test_evaluate_gen_a_set_against_itself(models, data_root, cache_dir, tmp_path):
    generated = tmp_path / "generated"
    for mid, vec, _ in models:
        write_vec(generated / f"{mid.replace('/', '_')}.h5", vec)     # dataset "vec"
    run_dir = tmp_path / "run"
    proc = _cli("task=evaluate_gen", f"generated={generated}", f"reference={data_root}",
                "reference_points=vec", f"n_reference={N_MODELS}", f"n_generated={N_MODELS}",
                "repeats=2", f"n_points={GEN_POINTS}", f"cache_dir={cache_dir}", run_dir=run_dir)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["cov_pct"] == 100.0
    assert metrics["mmd_x1e2"] < 1e-4
    assert metrics["jsd_x1e2"] == 0.0
    assert [r["n_generated"] for r in metrics["per_repeat"]] == [N_MODELS] * 2
    assert "| DeepCAD | 100.00 | 0.00 | 0.00 |" in proc.stdout


def test_evaluate_generation_half_the_reference(models, cache_dir):
    """Half the reference set as 'generated': COV 50 %, MMD > 0, JSD > 0."""
    from deepcad_lit.tasks.evaluate_gen import evaluate_generation
    reference = {mid: vec for mid, vec, _ in models}
    generated = {mid: vec for mid, vec, _ in models[: N_MODELS // 2]}
    report = evaluate_generation(generated, reference, n_reference=N_MODELS,
                                 n_generated=N_MODELS, n_points=GEN_POINTS, repeats=1,
                                 workers=2, cache_dir=cache_dir)
    s = report["summary"]
    assert s["cov_pct"] == pytest.approx(100 * (N_MODELS // 2) / N_MODELS)
    assert s["mmd_x1e2"] > 0 and s["jsd_x1e2"] > 0


def test_evaluate_ae_from_a_checkpoint(data_root, reference_dir, cache_dir, tmp_path):
    """ckpt=...: reconstruct the test split into the run dir, then score it (an untrained
    network: the numbers mean nothing, the plumbing is what is checked)."""
    ckpt = tiny_autoencoder_ckpt(tmp_path / "tiny.ckpt")
    run_dir = tmp_path / "run"
    _cli("task=evaluate_ae", f"ckpt={ckpt}", "data=deepcad", f"data.root={data_root}",
         "data.num_workers=0", f"gt_json={reference_dir / 'cad_json'}",
         f"cache_dir={cache_dir}", run_dir=run_dir)
    written = sorted(p.name for p in (run_dir / "predictions").glob("*.h5"))
    assert len(written) == N_MODELS
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["models"] == N_MODELS and metrics["gt_points"] == {"json": N_MODELS}
    assert 0 <= metrics["acc_cmd"] <= 1 and metrics["invalid"] <= N_MODELS


def test_evaluate_gen_builds_by_the_release_rules_and_counts_strict_beside(models, data_root,
                                                                         cache_dir, tmp_path):
    """Generated shapes with a sketch after their last extrusion (what a decoder often
    makes): built by the release's rules they are the models themselves (COV 100 %, every one
    valid), read strictly every one is invalid; both counts in metrics.json and the table."""
    from test_protocol import _dangling

    generated = tmp_path / "generated"
    for mid, vec, _ in models:
        write_vec(generated / f"{mid.replace('/', '_')}.h5", _dangling(vec))
    run_dir = tmp_path / "run"
    proc = _cli("task=evaluate_gen", f"generated={generated}", f"reference={data_root}",
                "reference_points=vec", f"n_reference={N_MODELS}", f"n_generated={N_MODELS}",
                "repeats=1", f"n_points={GEN_POINTS}", f"cache_dir={cache_dir}", run_dir=run_dir)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["protocol"] == "release"
    assert metrics["cov_pct"] == 100.0 and metrics["jsd_x1e2"] == 0.0
    assert metrics["valid_share"] == 1.0 and metrics["generated_invalid"] == 0
    assert metrics["valid_share_strict"] == 0.0
    assert metrics["generated_invalid_strict"] == N_MODELS
    assert metrics["generated_invalid_by_reason_strict"] == {
        "sketch rows after the last extrusion": N_MODELS}
    table = (run_dir / "table.md").read_text()
    assert "| valid % | valid % (strict) |" in table.splitlines()[0]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("| DeepCAD |"))
    assert line.startswith("| DeepCAD | 100.00 | 0.00 | 0.00 |") and line.endswith(
        "| 100.0 | 0.0 |")
    assert "valid (strict)" in table and "release's rules" in table
