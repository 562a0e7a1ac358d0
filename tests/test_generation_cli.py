"""Random generation end to end through the real CLI on the project's own procedural data:
the main job (a tiny autoencoder and a short GAN run, each writing checkpoints), then, in fresh
processes, ``task=generate`` (files, report, gallery, resume), ``task=evaluate_gen`` with both
baselines and ``task=interpolate`` from those checkpoints; and the per-model export job on
real vectors (STEP that reads back, STL, PNG)."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import convert_vectors

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str, run_dir: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, DEEPCAD_ROOT=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "deepcad_lit", *args,
                           f"hydra.run.dir={run_dir}"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    return proc


def _data(root: Path) -> list[str]:
    return ["data=procedural", f"data.root={root}", "data.generate.n=48",
            "data.generate.workers=2", "data.num_workers=0"]


@pytest.fixture(scope="module")
def main_run(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("gen")
    data_root, run = base / "proc", base / "main"
    proc = _cli(*_data(data_root), "data.batch_size=8", "model=autoencoder_tiny", "budget=0.6",
                "shares.autoencoder=0.5", "shares.gan=0.1", "n_reconstruct=4", "n_generate=4",
                "model.scheduler=null", "logger=csv", run_dir=run)
    (base / "console.txt").write_text(proc.stdout + proc.stderr)
    return data_root, run


def test_the_main_job_console_has_no_warning_a_user_cannot_act_on(main_run):
    """No Python warning and no Lightning remark about weights_only reach the console (the
    checkpoints load with weights_only=True, as the README says)."""
    import re
    _, run = main_run
    console = (run.parent / "console.txt").read_text()
    assert "weights_only" not in console, console[-3000:]
    warnings = [line for line in console.splitlines() if re.search(r"\w+Warning\b", line)]
    assert not warnings, "\n".join(warnings)


def test_the_main_job_writes_its_report(main_run):
    _, run = main_run
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["autoencoder"]["global_step"] > 0
    assert metrics["gan"]["train"]["iterations"] > 0
    assert metrics["gan"]["generate"]["drawn"] == 4
    report = (run / "report.md").read_text()
    for picture in ("reconstruction_gallery.png", "generated/gallery.png"):
        assert (run / picture).is_file() and f"]({picture})" in report
    assert (run / "gan" / "checkpoints" / "lgan.ckpt").is_file()
    # the CD over all test models beside the release's, in metrics.json, the report, the
    # console: task=evaluate_ae's figures of the same run
    s = metrics["reconstruction"]["summary"]
    evaluated = json.loads((run / "evaluate_ae" / "metrics.json").read_text())
    assert s["cd_median_all_x1e3"] == evaluated["cd_median_all_x1e3"]
    assert s["close_share"] == evaluated["close_share"] and 0 <= s["close_share"] <= 1
    assert "| invalid % | median CD x10^3, all models | close % |" in report
    console = (run.parent / "console.txt").read_text()
    assert f"over all {s['models']} (an invalid one as infinite): median CD x10^3 " in console


def test_generate_writes_its_files_and_resumes(main_run, tmp_path):
    from build123d import import_step

    data_root, run = main_run
    ckpt = run / "gan" / "checkpoints" / "lgan.ckpt"
    out = tmp_path / "out"
    proc = _cli("task=generate", f"ckpt={ckpt}", "n=8", f"out={out}", "workers=2",
                run_dir=tmp_path / "run")
    report = json.loads((out / "report.json").read_text())
    status = json.loads((out / "status.json").read_text())
    assert report["drawn"] == 8 and len(status) == 8
    assert len(list((out / "models").glob("*.h5"))) == 8
    valid = [m for m, s in status.items() if s == "valid"]
    assert report["valid"] == len(valid)
    assert report["valid_share"] == pytest.approx(len(valid) / 8)
    for mid in valid:
        for ext in (".step", ".stl", ".png"):
            assert (out / "models" / f"{mid}{ext}").is_file()
        assert import_step(str(out / "models" / f"{mid}.step")).volume > 0
    assert set(report["failures"]) == set(status) - set(valid)
    assert (out / "gallery.png").is_file() and "models/s" in proc.stdout
    # a rerun finds everything done and changes nothing
    before = {p.name: p.stat().st_mtime_ns for p in (out / "models").iterdir()}
    _cli("task=generate", f"ckpt={ckpt}", "n=8", f"out={out}", "workers=2",
         run_dir=tmp_path / "run2")
    assert {p.name: p.stat().st_mtime_ns for p in (out / "models").iterdir()} == before
    assert json.loads((out / "status.json").read_text()) == status


def test_evaluate_gen_with_baselines_and_interpolate(main_run, tmp_path):
    data_root, run = main_run
    ckpt = run / "gan" / "checkpoints" / "lgan.ckpt"
    _cli("task=evaluate_gen", f"ckpt={ckpt}", *_data(data_root), "n_generated=6",
         "n_reference=3", "repeats=2", "n_points=256", "baselines=true", "workers=2",
         f"cache_dir={tmp_path / 'clouds'}", run_dir=tmp_path / "eval")
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    methods = metrics["methods"]
    assert set(methods) == {"DeepCAD", "(a) uniform z, decoded", "(b) training models"}
    b = methods["(b) training models"]
    assert b["novelty"] == 0.0 and b["valid_share"] == 1.0     # training models, all valid
    for s in methods.values():
        assert 0 <= s["uniqueness"] <= 1 and 0 <= s["novelty"] <= 1
        if s["generated_sampled"] > s["generated_invalid"]:     # something to compare
            assert 0 <= s["cov_pct"] <= 100 and s["jsd_x1e2"] >= 0
    assert "(b) training models" in (tmp_path / "eval" / "table.md").read_text()

    split = json.loads((data_root / "train_val_test_split.json").read_text())
    a, b_id = split["test"][0], split["train"][0]
    ae = run / "checkpoints" / "last.ckpt"
    _cli("task=interpolate", f"ckpt={ae}", f"a={a}", f"b={b_id}", "k=3", *_data(data_root),
         "workers=2", run_dir=tmp_path / "interp")
    out = tmp_path / "interp" / "interpolation"
    assert (out / "strip.png").is_file()
    assert len(list(out.glob("step_*.h5"))) == 3


def test_export_model_on_real_vectors(deepcad_json_dir, tmp_path):
    from build123d import import_step
    from PIL import Image

    from deepcad_lit.cad.artifacts import export_model
    from deepcad_lit.cad.workers import sample_clouds
    from deepcad_lit.runs.generation import write_generated

    vecs = convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:4])
    paths = {mid: str(write_generated(tmp_path / f"{mid}.h5", mid, v))
             for mid, v in vecs.items()}
    (tmp_path / "broken.h5").write_bytes(b"no h5")
    paths["broken"] = str(tmp_path / "broken.h5")
    results = sample_clouds(paths, n_points=100, workers=2,
                            job=functools.partial(export_model, size=64))
    assert not results["broken"].valid and "cannot read" in results["broken"].reason
    for mid in vecs:
        assert results[mid].valid and results[mid].points.shape == (100, 3)
        assert import_step(str(tmp_path / f"{mid}.step")).volume > 0
        assert (tmp_path / f"{mid}.stl").stat().st_size > 84
        assert Image.open(tmp_path / f"{mid}.png").size == (64, 64)


# --- the protocol of generation, no network needed ---------------------------

class _Decoded:
    """A stand-in for the latent GAN and its autoencoder: "decodes" draw i into the given
    vector i (mod their number), so what generate() builds is known."""

    def __init__(self, vectors):
        from deepcad_lit.cad import macro as M
        self.vectors = [M.pad_vector(v) for v in vectors]
        self.truncations: list = []
        self.net = SimpleNamespace(config={"d_z": 1})     # baseline (a) draws z of 1: vector 0

    def sample(self, n, generator=None, truncation=None):
        import torch
        self.truncations.append(truncation)          # what reached the sampler, in order
        return torch.arange(n, dtype=torch.float32)[:, None]

    def decode_vectors(self, z):
        import torch
        return torch.as_tensor(np.stack([self.vectors[int(i) % len(self.vectors)]
                                         for i in z[:, 0]]))


@pytest.fixture(scope="module")
def decoded(deepcad_json_dir):
    """Four "decoded" real models: whole; with a dangling sketch after its last extrusion;
    with a segment that does not start with SOL; another whole one."""
    from deepcad_lit.cad import macro as M
    from test_protocol import _dangling

    vecs = list(convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:12]).values())
    good, other = vecs[0], vecs[1]
    two = next(v for v in vecs if (v[:, 0] == M.EXT_IDX).sum() >= 2)    # two extrusions
    ext = int(np.flatnonzero(two[:, 0] == M.EXT_IDX)[0])
    curve = next(r for r in two if r[0] in M.CURVE_COMMANDS)
    no_sol = np.insert(two, ext + 1, curve, axis=0)       # the 2nd segment starts with a curve
    return [good, _dangling(good), no_sol, other]


def test_generate_builds_by_the_release_rules_with_the_strict_count_beside(decoded, tmp_path):
    from build123d import import_step

    from deepcad_lit.cad.artifacts import read_vector_file
    from deepcad_lit.cad.errors import UsageError
    from deepcad_lit.tasks.generate import generate

    stub = _Decoded(decoded)
    out = tmp_path / "release"
    report = generate(stub, stub, out, 4, workers=1, stl=False, gallery_n=4, progress=False)
    assert report["protocol"] == "release" and "release" in report["protocol_label"]
    assert (report["drawn"], report["valid"]) == (4, 3)
    assert "does not start with SOL" in report["failures"]["000002"]
    strict = report["strict"]
    assert strict["protocol"] == "strict" and "strict" in strict["protocol_label"]
    assert (strict["valid"], strict["invalid"]) == (2, 2)
    assert strict["valid_share"] == 0.5
    assert strict["failures"]["000001"] == "sketch rows after the last extrusion"
    assert "curve before any SOL" in strict["failures"]["000002"]
    # the dangling sketch's model: its decoded rows kept in out_vec, its solid the model's
    np.testing.assert_array_equal(read_vector_file(out / "models" / "000001.h5"), decoded[1])
    volume = import_step(str(out / "models" / "000000.step")).volume
    assert import_step(str(out / "models" / "000001.step")).volume == pytest.approx(volume)
    assert json.loads((out / "report.json").read_text())["strict"]["valid"] == 2

    # protocol=strict: the rows as decoded, nothing beside
    strict_out = tmp_path / "strict"
    s = generate(stub, stub, strict_out, 4, workers=1, stl=False, step=False, gallery_n=0,
                 progress=False, protocol="strict")
    assert (s["protocol"], s["valid"]) == ("strict", 2) and "strict" not in s
    assert s["failures"]["000001"] == "sketch rows after the last extrusion"
    assert not (strict_out / "models" / "000001.png").exists()
    # a folder goes on with the protocol it was built by
    with pytest.raises(UsageError, match="built by the release protocol"):
        generate(stub, stub, out, 4, workers=1, progress=False, protocol="strict")
    with pytest.raises(UsageError, match="protocol='lenient'"):
        generate(stub, stub, tmp_path / "x", 4, workers=1, progress=False, protocol="lenient")


def test_the_main_job_reports_the_cd_over_all_models(tmp_path):
    """The main job's summary and report.md give the median CD over all test models and the
    close share beside the release's median, "-" where half or more are invalid."""
    from omegaconf import open_dict
    from test_train_cli import compose_run

    from deepcad_lit.tasks import main

    def summary(label, all_median):
        return {"models": 100, "protocol_label": label, "acc_cmd": 0.9, "acc_param": 0.6,
                "cd_median_x1e3": 176.1, "invalid_ratio": 0.24, "cd_median_all_x1e3": all_median,
                "close": 13, "close_share": 0.13, "close_cd_x1e3": 20.0,
                "invalid_by_reason": {}}
    result = {"autoencoder": {"global_step": 470, "metrics": {}, "best_checkpoint": "ae.ckpt"},
              "reconstruction": {"summary": summary("release protocol", 288.04),
                                 "strict": summary("strict", None), "eval_dir": "e",
                                 "gallery": "g.png", "reconstructions": "r", "step_files": 13},
              "machine": main.machine(), "data": "d", "finished": "now", "seconds": 60.0,
              "stage_seconds": {"autoencoder": 1.0}, "curves": {}}
    lines = main.summary_lines(tmp_path, result)
    assert ("    over all 100 (an invalid one as infinite): median CD x10^3 288.040; close "
            "(CD <= 20 x10^-3): 13 of 100 (13.00%)") in lines
    main_cfg = compose_run([], tmp_path / "run")
    with open_dict(main_cfg):
        del main_cfg["hydra"]
    md = main.write_markdown(tmp_path, main_cfg, result).read_text().splitlines()
    assert ("| this run (470 steps, 100 test models, release protocol) | 90.00 | 60.00 | "
            "176.100 | 24.00 | 288.040 | 13.00 |") in md
    assert ("| this run (470 steps, 100 test models, strict) | 90.00 | 60.00 | 176.100 | "
            "24.00 | - | 13.00 |") in md
    assert any(line.startswith("| the paper (full DeepCAD data") and line.endswith("| - | - |")
               for line in md)


def test_generate_and_the_main_job_report_both_counts(decoded, tmp_path, monkeypatch, capsys):
    """task=generate as the CLI composes it (protocol=release by default, the strict count
    printed beside), and the main job's summary and report.md lines."""
    from omegaconf import open_dict
    from test_train_cli import compose_run

    from deepcad_lit.tasks import generate as G
    from deepcad_lit.tasks import main

    stub = _Decoded(decoded)
    monkeypatch.setattr(G, "load_generator", lambda *a, **k: (stub, stub))
    out = tmp_path / "gen"
    cfg = compose_run(["task=generate", "ckpt=unused.ckpt", f"out={out}", "n=4", "workers=1",
                       "stl=false", "step=false", "progress=false"], tmp_path / "run")
    assert cfg.protocol == "release"
    report = G.run(cfg)
    printed = capsys.readouterr().out
    assert "3 valid (75.0%, release protocol)" in printed
    assert "strict (the decoded rows as they are): 2 valid (50.0%)" in printed
    bad = compose_run(["task=generate", "ckpt=unused.ckpt", f"out={out}", "protocol=lenient"],
                      tmp_path / "run")
    from deepcad_lit.cad.errors import UsageError
    with pytest.raises(UsageError):
        G.run(bad)

    result = {"autoencoder": {"global_step": 1, "metrics": {}, "best_checkpoint": "ae.ckpt"},
              "gan": {"train": {"iterations": 7, "checkpoint": "lgan.ckpt"},
                      "generate": report},
              "machine": main.machine(), "data": "d", "finished": "now", "seconds": 60.0,
              "stage_seconds": {"latent GAN + generate": 1.0}, "curves": {}}
    summary = "\n".join(main.summary_lines(tmp_path, result))
    assert "3 of 4 generated models valid (release protocol; strict: 2)" in summary
    main_cfg = compose_run([], tmp_path / "run")
    with open_dict(main_cfg):
        del main_cfg["hydra"]                    # the job's config, as the main job gets it
    md = main.write_markdown(tmp_path, main_cfg, result).read_text()
    assert "3 valid (75.00 %, release protocol); strict (the decoded rows as they are): 2 " \
           "valid (50.00 %)" in md


# --- the truncation of the GAN's noise ------------------------------------

@pytest.fixture(scope="module")
def small_data(deepcad_json_dir, tmp_path_factory) -> Path:
    """A data folder of 12 real models (cad_vec/ tree): 6 train, 6 test."""
    from deepcad_lit.cad import write_vec
    root = tmp_path_factory.mktemp("small_data")
    vecs = convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:14])
    ids = [f"0001/{stem}" for stem in list(vecs)[:12]]
    for mid in ids:
        write_vec(root / "cad_vec" / f"{mid}.h5", vecs[mid.split("/")[1]])
    (root / "train_val_test_split.json").write_text(
        json.dumps({"train": ids[:6], "validation": [], "test": ids[6:]}))
    return root


@pytest.fixture(scope="module")
def tiny_gan(tmp_path_factory) -> Path:
    """An untrained tiny latent GAN checkpoint naming an untrained tiny autoencoder's (path
    and hash), both as a trainer writes them: the plumbing is what the CLI tests check."""
    import lightning as L
    import torch

    from deepcad_lit.lit import CADAutoencoder, LatentGANModule
    from deepcad_lit.lit.frozen import file_sha256
    from deepcad_lit.models import CADTransformer, LatentCritic, LatentGenerator

    def save(module, path):
        trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
        trainer.strategy.connect(module)
        trainer.save_checkpoint(path)
        return path

    d = tmp_path_factory.mktemp("tiny_gan")
    torch.manual_seed(0)
    ae = save(CADAutoencoder(CADTransformer(d_model=32, n_heads=2, n_layers_enc=1,
                                            n_layers_dec=1, dim_ff=32, d_z=16,
                                            arg_embed_dim=8)), d / "ae.ckpt")
    return save(LatentGANModule(LatentGenerator(d_noise=8, d_z=16, d_hidden=16, n_hidden=1),
                                LatentCritic(d_z=16, d_hidden=16, n_hidden=1),
                                ae_ckpt=str(ae), ae_sha256=file_sha256(ae)), d / "lgan.ckpt")


def test_truncation_reaches_generate_through_the_cli(tiny_gan, tmp_path):
    out = tmp_path / "out"
    proc = _cli("task=generate", f"ckpt={tiny_gan}", "n=4", f"out={out}", "workers=1",
                "truncation=0.5", "stl=false", "step=false", "size=64", "progress=false",
                run_dir=tmp_path / "run")
    report = json.loads((out / "report.json").read_text())
    assert report["truncation"] == 0.5 and report["drawn"] == 4
    assert report["noise"].startswith("N(0, 1) noise truncated to |n| <= 0.5")
    assert "not the paper's protocol" in report["noise"]
    assert report["sampling"].endswith("every draw kept") and not report["valid_only"]
    assert "sampling: N(0, 1) noise truncated to |n| <= 0.5" in proc.stdout
    assert (out / "gallery.png").is_file()


def test_a_truncation_sweep_in_evaluate_gen_through_the_cli(tiny_gan, small_data, tmp_path):
    """truncation=[null,0.5]: one GAN row each from the one checkpoint, labelled, beside the
    baselines, in metrics.json and the table."""
    run = tmp_path / "eval"
    _cli("task=evaluate_gen", f"ckpt={tiny_gan}", f"reference={small_data}",
         "reference_points=vec", "n_generated=3", "n_reference=3", "repeats=1",
         "n_points=128", "baselines=true", "workers=1", "progress=false",
         "truncation=[null,0.5]", f"cache_dir={tmp_path / 'clouds'}", run_dir=run)
    metrics = json.loads((run / "metrics.json").read_text())
    methods = metrics["methods"]
    assert list(methods) == ["DeepCAD", "DeepCAD (truncation 0.5)", "(a) uniform z, decoded",
                             "(b) training models"]
    assert metrics["truncations"] == [None, 0.5] and metrics["truncation"] is None
    assert methods["DeepCAD"]["noise"] == "N(0, 1) noise (the paper's)"
    t = methods["DeepCAD (truncation 0.5)"]
    assert t["truncation"] == 0.5 and "not the paper's protocol" in t["noise"]
    assert "truncation" not in methods["(b) training models"]
    assert len(list((run / "generated_truncation_0.5").glob("*.h5"))) == 3
    assert len(list((run / "generated").glob("*.h5"))) == 3
    table = (run / "table.md").read_text()
    assert "| DeepCAD (truncation 0.5) | " in table and "NOT the paper's protocol" in table


@pytest.mark.parametrize("args", [["task=generate", "ckpt=lgan.ckpt"],
                                  ["task=evaluate_gen", "ckpt=lgan.ckpt"],
                                  []])                                   # the main job
def test_a_bad_truncation_is_refused_through_the_cli(args, tmp_path):
    from test_cli_errors import user_error
    error, fix = user_error([*args, "truncation=-1", f"hydra.run.dir={tmp_path / 'run'}"])
    assert error.startswith("truncation=-1 is not a truncation of the GAN's noise: it must "
                            "be a number > 0"), error
    assert "truncation=null" in fix
    assert not (tmp_path / "run" / "checkpoints").exists()      # refused before any training


def test_truncation_reaches_the_sampler_of_every_task(decoded, small_data, tmp_path,
                                                      monkeypatch):
    """task=generate, task=evaluate_gen (a sweep) and the main job's generation pass the
    config's truncation to the GAN's sampler; a folder goes on only with its truncation;
    valid_only is labelled as resampling."""
    from test_train_cli import compose_run

    from deepcad_lit.cad.errors import UsageError
    from deepcad_lit.runs import generation
    from deepcad_lit.tasks import evaluate_gen as E
    from deepcad_lit.tasks import generate as G
    from deepcad_lit.tasks import main, train_lgan

    stub = _Decoded(decoded)
    for module in (G, generation):     # task=generate's, and the one the others load with
        monkeypatch.setattr(module, "load_generator", lambda *a, **k: (stub, stub))
    quick = ["workers=1", "progress=false"]
    out = tmp_path / "gen"
    cfg = compose_run(["task=generate", "ckpt=unused.ckpt", f"out={out}", "n=4", "stl=false",
                       "step=false", "png=false", "truncation=0.5", *quick], tmp_path / "run")
    assert G.run(cfg)["truncation"] == 0.5 and stub.truncations == [0.5]
    with pytest.raises(UsageError, match=r"drawn from N\(0, 1\) noise truncated to \|n\| "
                                         r"<= 0.5.*asks for N\(0, 1\) noise \(the paper's\)"):
        G.generate(stub, stub, out, 4, workers=1, progress=False)
    report = G.generate(stub, stub, tmp_path / "valid", 2, workers=1, valid_only=True,
                        stl=False, step=False, png=False, progress=False)
    assert report["truncation"] is None and "valid_only" in report["sampling"]
    assert "resampling" in report["sampling"]

    stub.truncations.clear()
    cfg = compose_run(["task=evaluate_gen", "ckpt=unused.ckpt", f"reference={small_data}",
                       "reference_points=vec", "n_generated=2", "n_reference=2", "repeats=1",
                       "n_points=64", "truncation=[1.0,null,0.25]", "novelty=false",
                       f"cache_dir={tmp_path / 'clouds'}", *quick], tmp_path / "eval")
    result = E.run(cfg)
    assert stub.truncations == [1.0, None, 0.25]
    assert list(result["methods"]) == ["DeepCAD (truncation 1)", "DeepCAD",
                                       "DeepCAD (truncation 0.25)"]
    assert result["truncation"] == 1.0 and result["method"] == "DeepCAD (truncation 1)"
    with pytest.raises(UsageError, match="holds shapes drawn already"):
        E.run(compose_run(["task=evaluate_gen", f"generated={tmp_path}", "truncation=0.5",
                           *quick], tmp_path / "eval2"))

    stub.truncations.clear()
    monkeypatch.setattr(train_lgan, "run", lambda cfg: {"checkpoint": "lgan.ckpt",
                                                         "iterations": 1})
    cfg = compose_run(["truncation=0.25", "n_generate=2", *quick], tmp_path / "main")
    gen = main.train_and_generate(cfg, tmp_path / "main", "ae.ckpt")
    assert stub.truncations == [0.25] and gen["generate"]["truncation"] == 0.25
    assert compose_run([], tmp_path / "main2").truncation is None      # off by default
