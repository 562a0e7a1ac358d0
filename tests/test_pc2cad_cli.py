"""The CI smoke of point cloud to CAD: a tiny autoencoder trained a few real steps, the
point-cloud encoder a few steps on cached clouds of procedural data (task=train_pc2cad), then
``task=pc2cad`` in a fresh process on a folder holding a ``.ply`` scan, an ``.stl`` mesh (at
another scale and place) and a bad file: STEP files that read back where the inputs lie, the
vector files and pictures, the bad file reported and skipped; and evaluate_pc2cad's table.

The autoencoder is trained on one model only, so that whatever z the (barely trained)
encoder makes decodes into a solid: what is checked is the plumbing, not the accuracy."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import trimesh

from deepcad_lit.cad import read_vec
from deepcad_lit.data.pointclouds import PointCloudInputError
from deepcad_lit.lit.frozen import file_sha256

from test_train_cli import compose_run
from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
N_MODELS = 16
SMALL_NET = ["encoder.net.k=8", "encoder.net.mlps=[[8,8,16],[16,16,32],[32,32,64],[64,64,128]]",
             "encoder.net.head=[64]"]


@pytest.fixture(scope="module")
def proc(tmp_path_factory) -> Path:
    from deepcad_lit.data.convert import pack_tree
    from deepcad_lit.data.procedural import generate_dataset
    root = tmp_path_factory.mktemp("proc")
    generate_dataset(root, N_MODELS, seed=0, workers=1)
    pack_tree(root)
    return root


def _data(root: Path) -> list[str]:
    # a made data set without its generator: the fixed split (the stream needs the generator)
    return ["data=procedural", f"data.root={root}", "data.generate=null",
            "data.stream.enabled=false", "data.num_workers=0", "logger=none"]


@pytest.fixture(scope="module")
def trained(proc, tmp_path_factory) -> dict:
    """The autoencoder (30 steps on one model) and the encoder (2 steps on 8 models)."""
    from deepcad_lit.tasks import train, train_pc2cad

    base = tmp_path_factory.mktemp("runs")
    one = json.loads((proc / "train_val_test_split.json").read_text())["train"][0]
    repeated = ",".join([one] * 120)
    train.run(compose_run([
        *_data(proc), "model=autoencoder_tiny", "data.batch_size=4", "trainer.max_epochs=1",
        f"data.split_override={{train:[{repeated}],validation:[{one}],test:[{one}]}}",
        "test=false", "callbacks=model_checkpoint", "callbacks.model_checkpoint.monitor=null",
        "trainer.check_val_every_n_epoch=100"], base / "ae"))
    ae = base / "ae" / "checkpoints" / "last.ckpt"
    result = train_pc2cad.run(compose_run([
        "task=train_pc2cad", f"ae_ckpt={ae}", *_data(proc), "data.max_train=8", "batch_size=4",
        "epochs=1", "points.workers=2", "points.progress=false", "callbacks=model_checkpoint",
        *SMALL_NET], base / "pc"))
    return {"ae": ae, "pc": Path(result["best_checkpoint"]), "result": result, "one": one,
            "base": base}


def test_train_pc2cad_on_cached_clouds(trained, proc):
    result = trained["result"]
    assert result["ae_sha256"] == file_sha256(trained["ae"])
    assert result["global_step"] == 2 and result["train_models"] == 8      # 8 / 4 a batch
    assert trained["pc"].is_file() and "epoch_" in trained["pc"].name     # best by val/mse
    assert result["metrics"]["val/mse"] > 0 and "test/acc_cmd" in result["metrics"]
    cache = proc / "points_json_2048.h5"
    with h5py.File(cache, "r") as f:               # the selected ids only: 8 + 1 + 1 (+ fails)
        assert f.attrs["complete"] and int(f.attrs["n_done"]) + int(f.attrs["n_failed"]) == 10
    written = json.loads((trained["pc"].parents[1] / "metrics.json").read_text())
    assert written["best_checkpoint"] == str(trained["pc"])
    final = torch.load(written["final_checkpoint"], map_location="cpu", weights_only=True)
    assert final["global_step"] == 2 and final["hyper_parameters"]["ae_sha256"]
    # trained on clouds in the box frame (points.frame's default), which it records
    assert final["hyper_parameters"]["cloud_frame"] == "bbox"
    assert result["points"]["frame"] == "bbox"


def test_the_budget_benchmark_adds_its_recipe_only_where_no_experiment_is_named(tmp_path):
    """pc2cad_budget.py puts +experiment=pc2cad_cpu before a row's overrides, except where the
    row or the common overrides name an experiment (Hydra refuses a second value of the group):
    each such row composes, with the recipe's network and the row's own keys."""
    bench = load_benchmark("pc2cad_budget")
    recipe = ["+experiment=pc2cad_cpu"]
    assert bench.with_recipe(recipe, [], ["points.hole=0.2"]) == [*recipe, "points.hole=0.2"]
    row = ["+experiment=pc2cad_mix", "encoder.validity_weight=1"]
    assert bench.with_recipe(recipe, [], row) == row
    assert bench.with_recipe(recipe, ["+experiment=pc2cad_small_data"], ["x=1"]) == ["x=1"]
    base = ["task=train_pc2cad", "ae_ckpt=x"]
    cfg = compose_run([*base, *bench.with_recipe(recipe, [], row)], tmp_path / "a")
    assert cfg.points.mix.share == 0.5 and cfg.encoder.validity_weight == 1
    assert cfg.encoder.net.k == 16                          # pc2cad_cpu's, through the row's
    plain = compose_run([*base, *bench.with_recipe(recipe, [], ["points.hole=0.2"])],
                        tmp_path / "b")
    assert plain.encoder.net.k == 16 and plain.points.hole == 0.2


def test_the_small_data_recipe_is_what_its_benchmark_rows_ran(tmp_path):
    """conf/experiment/pc2cad_small_data.yaml composes to the overrides docs/levers.md's 30-minute
    rows ran (benchmarks/pc2cad_budget.py with +experiment=pc2cad_cpu and these)."""
    from omegaconf import OmegaConf
    base = ["task=train_pc2cad", "ae_ckpt=x"]
    recipe = compose_run([*base, "+experiment=pc2cad_small_data"], tmp_path / "a")
    measured = compose_run([*base, "+experiment=pc2cad_cpu", "batch_size=32", "points.n=8192",
                            "points.subsample=2048", "points.noise_up_to=0.02",
                            "points.jitter=0.002", "monitor=val/acc_cmd", "monitor_mode=max",
                            "encoder.decoder_loss=1.0"],
                           tmp_path / "b")
    for key in ("encoder", "points", "data"):
        assert OmegaConf.to_container(recipe[key]) == OmegaConf.to_container(measured[key]), key
    for key in ("batch_size", "monitor", "monitor_mode"):
        assert recipe[key] == measured[key], key


def test_the_small_data_recipe_trains_and_keeps_the_best_by_val_acc(trained, proc, tmp_path):
    """+experiment=pc2cad_small_data: a dense pool of its own (points_json_<n>.h5), subsets of
    it, the checkpoint kept by val/acc_cmd (scored every epoch for it, whatever
    acc_every_n_epochs said); the decoder's cross-entropy beside the MSE."""
    from deepcad_lit.tasks import train_pc2cad

    cfg = compose_run([
        "task=train_pc2cad", f"ae_ckpt={trained['ae']}", *_data(proc), "data.max_train=8",
        "+experiment=pc2cad_small_data", "batch_size=4", "epochs=2", "points.n=1024",
        "points.subsample=512", "points.workers=2", "points.progress=false",
        "callbacks=model_checkpoint", "test=false", "encoder.decoder_loss=0.5", *SMALL_NET],
        tmp_path / "run")
    assert cfg.encoder.acc_every_n_epochs == 2                     # the CPU recipe's
    result = train_pc2cad.run(cfg)
    assert cfg.encoder.acc_every_n_epochs == 1                     # made every epoch
    metrics = result["metrics"]
    assert {"val/acc_cmd", "val/decoder_ce", "train/decoder_ce"} <= set(metrics)
    assert result["points"]["subsample"] == 512 and result["global_step"] == 4
    state = torch.load(result["best_checkpoint"], map_location="cpu", weights_only=True)
    keys = [k for k in state["callbacks"] if k.startswith("ModelCheckpoint")]
    assert keys and "'monitor': 'val/acc_cmd', 'mode': 'max'" in keys[0]   # its state key
    kept = state["callbacks"][keys[0]]
    assert kept["best_model_path"] == result["best_checkpoint"]
    assert state["hyper_parameters"]["decoder_loss"] == 0.5
    with h5py.File(proc / "points_json_1024.h5", "r") as f:
        assert f.attrs["complete"] and f["points"].shape[1] == 1024


@pytest.fixture(scope="module")
def inputs(trained, proc, tmp_path_factory) -> dict:
    """A folder: the one model's solid as an STL mesh (x 40, moved) and a PLY scan of it,
    and an empty .xyz."""
    from deepcad_lit.cad.points import to_trimesh
    from deepcad_lit.cad.solid import build_solid
    folder = tmp_path_factory.mktemp("inputs")
    mid = trained["one"]
    mesh = to_trimesh(build_solid(read_vec(proc / "cad_vec" / f"{mid}.h5")))
    mesh.apply_scale(40.0)
    mesh.apply_translation([100.0, -20.0, 5.0])
    mesh.export(folder / "part.stl")
    scan = trimesh.sample.sample_surface(mesh, 3000, seed=1)[0]
    trimesh.PointCloud(scan).export(folder / "scan.ply")
    (folder / "broken.xyz").write_text("")
    return {"folder": folder, "bounds": mesh.bounds}


def test_pc2cad_on_a_scan_and_a_mesh_in_a_fresh_process(trained, inputs, tmp_path):
    from build123d import import_step

    run_dir = tmp_path / "run"
    env = {**os.environ, "DEEPCAD_ROOT": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "deepcad_lit", "task=pc2cad", f"input={inputs['folder']}",
         f"ckpt={trained['pc']}", f"hydra.run.dir={run_dir}", "workers=2", "progress=false"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((run_dir / "report.json").read_text())
    status = {Path(f["input"]).name: f for f in report["files"]}
    broken = status["broken.xyz"]
    assert broken["status"] == "bad" and "empty file" in broken["reason"]
    assert "broken.xyz" in proc.stdout + proc.stderr                 # reported, then skipped
    lo, hi = inputs["bounds"]
    for name in ("part", "scan"):
        assert status[f"{name}.{'stl' if name == 'part' else 'ply'}"]["status"] == "done"
        solid = import_step(str(run_dir / f"{name}.step"))          # reads back
        assert solid.volume > 0
        box = solid.bounding_box()
        b_lo = np.array([box.min.X, box.min.Y, box.min.Z])
        b_hi = np.array([box.max.X, box.max.Y, box.max.Z])
        # placed on the input's box: centred on it, its largest extent the input's (what the
        # placement does whatever the barely trained encoder decodes)
        size = (hi - lo).max()
        np.testing.assert_allclose((b_lo + b_hi) / 2, (lo + hi) / 2, atol=0.02 * size)
        assert (b_hi - b_lo).max() == pytest.approx(size, rel=0.02)
        with h5py.File(run_dir / f"{name}.h5", "r") as f:
            vec = f["vec"][()]
            assert vec.shape[1] == 17 and f.attrs["valid"] and f["points"].shape == (2048, 3)
            assert f.attrs["frame"] == "bbox" and f.attrs["normalize"] == "bbox"
            assert f.attrs["decode"] == "fit"                            # the task's default
            # the fit check: its candidates made and built, the winner's fit to the input (the
            # autoencoder knows one model, so the winner is that model: a close fit)
            assert f.attrs["fit_candidates"] >= f.attrs["fit_built"] >= 1
            assert 0 <= f.attrs["fit_cd"] < 5e-3, f.attrs["fit_cd"]
            entry = status[f"{name}.{'stl' if name == 'part' else 'ply'}"]
            assert entry["fit_source"] == f.attrs["fit_source"]
            assert entry["fit_cd"] == pytest.approx(f.attrs["fit_cd"])
            np.testing.assert_allclose(f.attrs["placed_box"], [b_lo, b_hi], rtol=1e-3,
                                       atol=1e-3 * size)
            np.testing.assert_allclose(np.abs(f["points"][()]).max(), 0.75, atol=1e-5)
        np.testing.assert_array_equal(read_vec(run_dir / f"{name}.h5"), vec)
        png = (run_dir / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_checkpoint_of_the_dataset_frame_still_runs_and_says_how_to_mend_it(
        trained, inputs, tmp_path, caplog):
    """A checkpoint of before points.frame (no frame among its hyperparameters): loaded as
    the dataset frame; task=pc2cad runs it and warns, naming the fix."""
    from deepcad_lit.tasks import pc2cad
    raw = torch.load(trained["pc"], map_location="cpu", weights_only=True)
    del raw["hyper_parameters"]["cloud_frame"]
    old = tmp_path / "old.ckpt"
    torch.save(raw, old)
    assert pc2cad.load_model(old).cloud_frame == "dataset"
    with caplog.at_level("WARNING"):
        summary = pc2cad.run(compose_run(
            ["task=pc2cad", f"input={inputs['folder'] / 'scan.ply'}", f"ckpt={old}",
             "workers=0", "progress=false", f"out={tmp_path / 'out'}"], tmp_path / "run"))
    assert summary["frame"] == "dataset" and summary["done"] + summary["invalid"] == 1
    assert "trained on clouds in the dataset frame" in caplog.text
    assert "points.frame=bbox" in caplog.text


def test_one_bad_file_is_one_clear_error(trained, inputs, tmp_path):
    from deepcad_lit.tasks import pc2cad
    bad = inputs["folder"] / "broken.xyz"
    cfg = compose_run(["task=pc2cad", f"input={bad}", f"ckpt={trained['pc']}"], tmp_path)
    with pytest.raises(PointCloudInputError, match=r"broken\.xyz: empty file"):
        pc2cad.run(cfg)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        pc2cad.run(compose_run(["task=pc2cad", f"input={tmp_path / 'none.ply'}",
                                f"ckpt={trained['pc']}"], tmp_path))
    from deepcad_lit.cad.errors import UsageError
    with pytest.raises(UsageError, match="protocol='lenient' is not a protocol"):
        pc2cad.run(compose_run(["task=pc2cad", f"input={bad}", f"ckpt={trained['pc']}",
                                "protocol=lenient"], tmp_path))


def test_evaluate_pc2cad_scores_every_decode_and_the_rules_rows_pass_the_rules(
        trained, proc, tmp_path):
    """task=evaluate_pc2cad: the paper's rows (argmax), the same rows decoded by the rules
    decode and by the fit check beside them, labelled; every prediction of a rules row passes
    the command rules; every fit row's file records its fit, made from the input alone."""
    from deepcad_lit.data.results import load_predictions
    from deepcad_lit.models.validity import syntax_valid_probability
    from deepcad_lit.tasks import evaluate_pc2cad

    out = tmp_path / "ev"
    result = evaluate_pc2cad.run(compose_run([
        "task=evaluate_pc2cad", f"ckpt={trained['pc']}", *_data(proc), "noise=[0.0]",
        "workers=0", "progress=false", "points.progress=false"], out))
    assert [(r["method"], r["decode"]) for r in result["rows"]
            if r.get("protocol", "release") == "release"] == [
        ("Ours", "argmax"), ("Autoencoder (same ids)", "argmax"),
        ("Ours", "rules"), ("Autoencoder (same ids)", "rules"), ("Ours", "fit")]
    table = (out / "table.md").read_text()
    assert "| Ours (release protocol) |" in table
    assert "| Ours (release protocol, rules decode) |" in table
    assert "| Ours (release protocol, fit decode) |" in table
    # each row's solid as task=pc2cad writes it, placed on the input's box, scored beside
    placed = [r for r in result["rows"] if r.get("protocol") == "placed"]
    assert [(r["method"], r["decode"]) for r in placed] == [
        ("Ours", "argmax"), ("Autoencoder (same ids)", "argmax"),
        ("Ours", "rules"), ("Autoencoder (same ids)", "rules"), ("Ours", "fit")]
    assert "| Ours (placed on the input, fit decode) |" in table
    for r in placed:
        assert 0 <= r["invalid_ratio"] <= 1 and r["models"] > 0
    fit = result["train_fit"]                   # the encoder on its own training clouds
    assert fit["models"] > 0 and fit["mse"] >= 0
    assert all(0 <= fit[d]["acc_cmd"] <= 1 for d in ("argmax", "rules"))
    assert "The training split's clouds" in table
    fits, _ = load_predictions(out / "predictions_ours_fit")
    assert fits and all(p.decode == "fit" for p in fits)
    for p in fits:
        assert p.attrs["fit_candidates"] >= p.attrs["fit_built"] >= 1
        assert np.isfinite(p.attrs["fit_cd"]) and p.attrs["fit_source"]
    preds, unreadable = load_predictions(out / "predictions_ours_rules")
    assert preds and not unreadable
    for p in preds:
        rows = torch.as_tensor(p.out_vec[:, 0])
        one_hot = torch.nn.functional.one_hot(rows, 6).double()[None]
        assert float(syntax_valid_probability(one_hot)[0]) == 1.0, p.id
        assert p.decode == "rules"
    with pytest.raises(Exception, match="decode=\\['beam'\\]"):
        evaluate_pc2cad.run(compose_run(["task=evaluate_pc2cad", f"ckpt={trained['pc']}",
                                         *_data(proc), "decode=beam"], tmp_path / "bad"))


def test_resume_skips_done_inputs(trained, inputs, tmp_path):
    """In process, inline workers: a second run over the same folder does nothing again."""
    from deepcad_lit.tasks import pc2cad
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "scan.ply").write_bytes((inputs["folder"] / "scan.ply").read_bytes())
    overrides = ["task=pc2cad", f"input={folder}", f"ckpt={trained['pc']}", "workers=0",
                 "progress=false", f"out={tmp_path / 'out'}"]
    first = pc2cad.run(compose_run(overrides, tmp_path / "a"))
    assert first["done"] == 1
    second = pc2cad.run(compose_run(overrides, tmp_path / "b"))
    assert second["skipped"] == 1 and second["done"] == 0
    # another decode is another output: done again, not skipped
    third = pc2cad.run(compose_run([*overrides, "decode=argmax"], tmp_path / "c"))
    assert third["skipped"] == 0 and third["done"] + third["invalid"] == 1
    with h5py.File(tmp_path / "out" / "scan.h5", "r") as f:
        assert f.attrs["decode"] == "argmax"


class _KnownVector(torch.nn.Module):
    """A stand-in encoder whose decoder gives one known vector for every cloud."""

    use_normals = False

    def __init__(self, vec: np.ndarray, frame: str):
        super().__init__()
        from deepcad_lit.cad import macro as Mc
        self.vec, self.cloud_frame = Mc.pad_vector(vec, Mc.MAX_TOTAL_LEN), frame

    def forward(self, points):
        return torch.zeros(len(points), 4)

    def decode_vectors(self, z, decode="argmax"):
        return torch.as_tensor(np.stack([self.vec] * len(z)))


def test_the_solid_is_placed_where_the_scan_is(deepcad_json_dir, tmp_path, caplog):
    """task=pc2cad on an STL of a real model x 40, moved, whose decoded vector is the model's
    own (dataset frame, its box not centred): the STEP's box is the mesh's. A dataset-frame
    encoder's solid is placed the same way, with a warning."""
    from build123d import import_step

    from deepcad_lit.cad import build_solid, load_json
    from deepcad_lit.cad.points import to_trimesh
    from deepcad_lit.tasks import pc2cad

    vec = load_json(deepcad_json_dir / "00010065.json").to_vector("release")
    mesh = to_trimesh(build_solid(vec))
    mesh.apply_scale(40.0)
    mesh.apply_translation([100.0, -20.0, 5.0])
    (tmp_path / "in").mkdir()
    mesh.export(tmp_path / "in" / "part.stl")
    size = (mesh.bounds[1] - mesh.bounds[0]).max()
    for frame in ("bbox", "dataset"):
        with caplog.at_level("WARNING"):
            (item,) = pc2cad.pc2cad(_KnownVector(vec, frame), [tmp_path / "in" / "part.stl"],
                                    tmp_path / frame, workers=0, progress=False)
        assert item.status == "done", item.reason
        box = import_step(str(tmp_path / frame / "part.step")).bounding_box()
        np.testing.assert_allclose([box.min.X, box.min.Y, box.min.Z], mesh.bounds[0],
                                   atol=0.01 * size)
        np.testing.assert_allclose([box.max.X, box.max.Y, box.max.Z], mesh.bounds[1],
                                   atol=0.01 * size)
        assert ("trained on clouds in the dataset frame" in caplog.text) == (frame == "dataset")
    # the script beside the STEP file rebuilds the placed solid, in a fresh process
    from deepcad_lit.cad.code_check import compare, measure_step, run_scripts
    script = tmp_path / "bbox" / "part.py"
    assert "part = part.scale(" in script.read_text()
    (got,) = run_scripts([script], workers=1)
    assert compare(measure_step(tmp_path / "bbox" / "part.step"), got, 1e-6) == []


def test_the_picture_shows_input_and_model_whole(deepcad_json_dir, tmp_path):
    """build_export_job's PNG (no network needed): the input points beside the solid, both
    whole, at one scale -- a cloud half the solid's size is drawn half as wide."""
    from PIL import Image

    from deepcad_lit.cad import build_solid, load_json
    from deepcad_lit.cad.points import sample_points
    from deepcad_lit.tasks.pc2cad import build_export_job

    vec = load_json(deepcad_json_dir / "00010065.json").to_vector("release")
    cloud = np.asarray(sample_points(build_solid(vec), 2048, 0)) * 0.5 + [2.0, 0.0, 0.0]
    payload = {"vec": vec, "name": "x", "points": cloud, "size": 96, "scale": 1.0,
               "center": [0.0, 0.0, 0.0], "step": str(tmp_path / "x.step"),
               "png": str(tmp_path / "x.png")}
    build_export_job(payload, 0, 0)
    with Image.open(tmp_path / "x.png") as im:
        img = np.asarray(im.convert("RGB"))
    widths = []
    for tile in (img[:, : img.shape[1] // 2], img[:, img.shape[1] // 2:]):
        shaded = np.any(tile < 200, axis=2)
        shaded[: 30] = False                      # the labels over the tiles
        shaded[-30:] = False                      # the caption under them
        xs = np.nonzero(shaded.any(axis=0))[0]
        widths.append(np.ptp(xs))
    assert 0.4 < widths[0] / widths[1] < 0.6, widths


def test_the_solid_is_built_by_the_release_rules_as_generate_does(deepcad_json_dir, tmp_path):
    """A decoded vector with a dangling sketch after its last extrusion: protocol=release
    (the default) drops those rows and builds, protocol=strict refuses it."""
    from deepcad_lit.cad import load_json
    from deepcad_lit.cad import macro as Mc
    from deepcad_lit.cad.errors import CADFormatError
    from deepcad_lit.tasks.pc2cad import build_export_job

    vec = load_json(deepcad_json_dir / "00010065.json").to_vector("release")
    body = vec[vec[:, 0] != Mc.EOS_IDX]
    sol = np.full((1, Mc.N_COLS), Mc.PAD_VAL, dtype=np.int64)
    sol[0, 0] = Mc.SOL_IDX
    dangling = np.concatenate([body, sol, body[1:2], Mc.eos_row()[None]]).astype(np.int64)
    assert body[1, 0] != Mc.SOL_IDX                    # a curve after the new SOL
    cloud = np.random.default_rng(0).uniform(-0.5, 0.5, (256, 3))

    def payload(name, protocol):
        return {"vec": dangling, "name": name, "points": cloud, "size": 64, "scale": 1.0,
                "center": [0.0, 0.0, 0.0], "step": str(tmp_path / f"{name}.step"),
                "png": str(tmp_path / f"{name}.png"), "protocol": protocol}
    build_export_job(payload("release", "release"), 0, 0)
    assert (tmp_path / "release.step").is_file()
    with pytest.raises(CADFormatError, match="after the last extrusion"):
        build_export_job(payload("strict", "strict"), 0, 0)


def test_the_scans_benchmark_scores_the_fit_and_the_dataset_frame_reference(trained, proc):
    """benchmarks/pc2cad_scans.py's figures: a model's prediction from its dataset-frame cloud
    (in the checkpoint's frame), a placed box against the scan's, the per-kind summary."""
    from deepcad_lit.data.results import find_gt_json

    bench = load_benchmark("pc2cad_scans")
    one = trained["one"]
    ref = bench.dataset_frame_reference(str(trained["pc"]),
                                        [(one, find_gt_json(proc / "cad_json", one))], 1)
    assert ref[one]["valid"] and 0 <= ref[one]["cd_dataset_x1e3"] < np.inf
    fit = bench.box_fit(np.array([[1.0, 1, 1], [3, 5, 3]]), np.array([[0.0, 0, 0], [2, 2, 2]]))
    assert fit["extent_ratio"] == [1.0, 2.0, 1.0]
    assert fit["centre_offset"] == pytest.approx(np.sqrt(6) / 2)
    rows = [{"kind": "stl", "read_back": True, "cd_x1e3": 4.0, "cd_dataset_x1e3": 2.0,
             "extent_ratio": [1.0, 1.1, 1.0], "centre_offset": 0.01},
            {"kind": "stl", "read_back": False, "cd_dataset_x1e3": 1.0},
            {"kind": "ply", "read_back": True, "cd_x1e3": 3.0, "cd_dataset_x1e3": None,
             "extent_ratio": [1.0, 1.0, 1.0], "centre_offset": 0.0}]
    summary = bench.summarize(rows)
    assert summary["stl"]["step_read_back"] == 1 and summary["stl"]["cd_ratio"] == 2.0
    assert summary["stl"]["extent_error_median"] == pytest.approx(0.1)
    assert summary["ply"]["cd_ratio"] is None and summary["ply"]["cd_median_x1e3"] == 3.0


def test_the_placed_figures_use_the_frame_the_encoder_read(trained, proc, tmp_path):
    """runs.pc2cad.input_frames: the box frame of each test cloud drawn in the dataset frame
    (noise included) is the one that maps it onto the box-frame cloud the encoder reads: the
    same draw, framed last."""
    from omegaconf import OmegaConf

    from deepcad_lit.runs.pc2cad import build_datamodule, input_frames
    cfg = compose_run(["task=evaluate_pc2cad", f"ckpt={trained['pc']}", *_data(proc),
                       "points.progress=false"], tmp_path)
    points = dict(OmegaConf.to_container(cfg.points, resolve=True))

    def dm(frame):
        return build_datamodule(cfg, points={**points, "noise": 0.02, "frame": frame},
                                max_train=0, max_val=0)
    frames = input_frames(dm("dataset"))
    boxed = dm("bbox")
    boxed.setup("test")
    raw = dm("dataset")
    raw.setup("test")
    for a, b in zip(boxed.test_dataloader(), raw.test_dataloader()):
        for mid, framed, cloud in zip(a["id"], a["points"].numpy(), b["points"].numpy()):
            np.testing.assert_allclose(frames[mid].to_frame(cloud[:, :3]), framed[:, :3],
                                       atol=1e-5)
    assert frames
