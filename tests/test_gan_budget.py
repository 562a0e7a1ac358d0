"""benchmarks/gan_budget.py: the latent GAN's lever rows at an equal budget. Its rows, resume,
failures and baselines with the runs stood in for (fast); end to end at toy size through the
real tasks (an untrained tiny autoencoder, 48 procedural models, a few seconds a training;
slow: each of its five processes starts torch and Lightning)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


def benchmark_module():
    return load_benchmark("gan_budget")


def test_rows_are_a_name_and_overrides():
    gb = benchmark_module()
    assert gb.parse_row("lr 1e-3: model.lr=1e-3") == ("lr 1e-3", ["model.lr=1e-3"])
    assert gb.parse_row("paper:") == ("paper", [])
    assert gb.parse_row(" wide : model.generator.d_hidden=1024  model.critic.d_hidden=1024") \
        == ("wide", ["model.generator.d_hidden=1024", "model.critic.d_hidden=1024"])
    assert list(gb.parse_rows([])) == ["paper"]
    for bad in ("paper", ": model.lr=1", "s: seed=3", "b: budget=5", "d: data=shared0001",
                "h: hydra.run.dir=x", "n: model.lr"):
        with pytest.raises(ValueError):
            gb.parse_row(bad)
    with pytest.raises(ValueError, match="another row"):
        gb.parse_rows(["lr 1e-3: model.lr=1e-3", "lr-1e-3: model.lr=2e-3"])    # one folder


def test_summary_skips_what_a_seed_could_not_measure():
    gb = benchmark_module()
    seeds = [{"iterations": 10, "valid_share": 0.5, "cov_pct": None},
             {"iterations": 30, "valid_share": 0.0, "cov_pct": None},
             {"iterations": 20, "valid_share": 1.0, "cov_pct": 40.0}]
    s = gb.summarize(seeds)
    assert s["median"]["iterations"] == 20 and s["min"]["iterations"] == 10
    assert s["median"]["valid_share"] == 0.5 and s["min"]["valid_share"] == 0.0
    assert s["median"]["cov_pct"] == 40.0 and s["n"]["cov_pct"] == 1
    assert s["median"]["minutes"] is None and s["n"]["minutes"] == 0
    assert gb._number(float("nan")) is None and gb._number(True) is None


def _arg(cmd: list[str], key: str) -> str | None:
    return next((a.split("=", 1)[1] for a in cmd if a.startswith(key + "=")), None)


class FakeRuns:
    """Stands in for the subprocesses: writes what task=train_lgan / task=evaluate_gen write
    (their metrics.json), fails a training with ``model.no_such_key=1``; counts the runs."""

    def __init__(self):
        self.calls: list[list[str]] = []

    def __call__(self, cmd: list[str], log: Path) -> tuple[int, float]:
        self.calls.append(cmd)
        log.parent.mkdir(parents=True, exist_ok=True)
        run = Path(_arg(cmd, "hydra.run.dir"))
        task, seed = _arg(cmd, "task"), int(_arg(cmd, "seed") or 0)
        if task == "train_lgan":
            if "model.no_such_key=1" in cmd:
                log.write_text("...\nerror: Could not override 'model.no_such_key'\n")
                return 2, 1.0
            ckpt = run / "checkpoints" / "lgan.ckpt"
            ckpt.parent.mkdir(parents=True)
            ckpt.write_bytes(b"")
            iterations = 100 + 10 * seed + (50 if "model.lr=1e-3" in cmd else 0)
            (run / "metrics.json").write_text(json.dumps({
                "checkpoint": str(ckpt), "iterations": iterations,
                "critic_steps": 5 * iterations, "seconds": 3.0}))
        elif task == "evaluate_gen":
            def figures(valid):
                return {"cov_pct": float("nan") if valid == 0 else 40.0 + seed,
                        "mmd_x1e2": 2.0, "jsd_x1e2": 9.0, "novelty": 1.0, "uniqueness": 0.9,
                        "valid_share": valid, "valid_share_strict": valid / 2,
                        "generated_sampled": 4}
            main = figures(0.25 * seed)
            methods = {"DeepCAD": main}
            if _arg(cmd, "baselines") == "true":
                methods.update({"(a) uniform z, decoded": figures(0.5),
                                "(b) training models": {**figures(1.0), "novelty": 0.0}})
            run.mkdir(parents=True)
            (run / "metrics.json").write_text(json.dumps({**main, "method": "DeepCAD",
                                                          "methods": methods}))
        return 0, 1.0


def _main(gb, monkeypatch, capsys, runs, args: list[str]) -> tuple[int, dict, str]:
    monkeypatch.setattr(gb, "run_logged", runs)
    monkeypatch.setattr(gb, "fit_minutes", lambda ckpt: None)    # no real checkpoint to read
    monkeypatch.setattr(sys, "argv", ["gan_budget.py", *args])
    with pytest.raises(SystemExit) as exit_:
        gb.main()
    out = capsys.readouterr().out
    return exit_.value.code, json.loads(out.strip().splitlines()[-1]), out


def test_rows_seeds_failures_baselines_and_resume(tmp_path, monkeypatch, capsys):
    gb = benchmark_module()
    ae = tmp_path / "ae.ckpt"
    ae.write_bytes(b"")
    args = ["--ae", str(ae), "--minutes", "1.35", "--seeds", "2", "--out", str(tmp_path / "o"),
            "--row", "paper:", "--row", "lr 1e-3: model.lr=1e-3",
            "--row", "bad: model.no_such_key=1", "data.root=/data/procedural"]
    runs = FakeRuns()
    code, line, out = _main(gb, monkeypatch, capsys, runs, args)
    assert code == 1                                    # a seed failed
    tasks = [_arg(c, "task") for c in runs.calls]
    assert tasks[0] == "encode" and tasks.count("encode") == 1     # before the first training
    assert tasks.count("train_lgan") == 6 and tasks.count("evaluate_gen") == 4
    for c in runs.calls:                                # every run: the data and its root
        assert "data=procedural" in c and "data.root=/data/procedural" in c
    train = [c for c in runs.calls if _arg(c, "task") == "train_lgan"]
    assert all(_arg(c, "budget") == "1.35" and _arg(c, "ae_ckpt") == str(ae) for c in train)
    evals = [c for c in runs.calls if _arg(c, "task") == "evaluate_gen"]
    assert [_arg(c, "baselines") for c in evals] == ["true", "false", "false", "false"]
    assert all(_arg(c, "n_generated") == "200" and _arg(c, "n_reference") == "100"
               and _arg(c, "repeats") == "1" for c in evals)
    assert [_arg(c, "hydra.run.dir") for c in train[:2]] == [
        str(tmp_path / "o" / "paper" / f"seed_{s}" / "train") for s in (0, 1)]
    assert str(tmp_path / "o" / "lr_1e_3" / "seed_0" / "train") == _arg(train[2], "hydra.run.dir")

    assert list(line["rows"]) == ["paper", "lr 1e-3", "bad"]
    paper, lr = line["rows"]["paper"], line["rows"]["lr 1e-3"]
    assert [s["iterations"] for s in paper["seeds"]] == [100, 110]
    assert paper["median"]["iterations"] == 105 and lr["min"]["iterations"] == 150
    assert paper["min"]["valid_share"] == 0.0 and paper["median"]["valid_share"] == 0.125
    assert paper["median"]["cov_pct"] == 41.0 and paper["n"]["cov_pct"] == 1   # seed 0: nan
    assert paper["seeds"][0]["cov_pct"] is None and paper["seeds"][0]["minutes"] is None
    assert lr["overrides"] == ["model.lr=1e-3"] and not lr["failed"]
    bad = line["rows"]["bad"]
    assert bad["seeds"] == [] and [f["seed"] for f in bad["failed"]] == [0, 1]
    assert bad["failed"][0]["stage"] == "train" and "no_such_key" in bad["failed"][0]["tail"]
    assert set(line["baselines"]) == {"(a) uniform z, decoded", "(b) training models"}
    assert line["baselines"]["(b) training models"]["novelty"] == 0.0
    assert line["minutes"] == 1.35 and line["data"] == "procedural" and line["cpu"]
    assert "| paper | - | 2 | 105 | " in out and "| bad | model.no_such_key=1 | 0 (2 failed) |" in out
    assert "| (b) training models | " in out
    assert (tmp_path / "o" / "bad" / "seed_1" / "error.json").is_file()

    # resume: the finished seeds are read back, only the failed ones run again
    runs = FakeRuns()
    code, again, out = _main(gb, monkeypatch, capsys, runs, args)
    assert code == 1 and [_arg(c, "task") for c in runs.calls] == ["encode", "train_lgan",
                                                                   "train_lgan"]
    assert all("model.no_such_key=1" in c for c in runs.calls[1:])
    assert again["rows"]["paper"] == paper and again["baselines"] == line["baselines"]
    # a finished training whose scoring was lost is only scored again
    (tmp_path / "o" / "paper" / "seed_1" / "result.json").unlink()
    runs = FakeRuns()
    _main(gb, monkeypatch, capsys, runs, args)
    assert [_arg(c, "task") for c in runs.calls] == ["evaluate_gen", "encode", "train_lgan",
                                                     "train_lgan"]      # and the failed ones
    assert _arg(runs.calls[0], "hydra.run.dir") == str(tmp_path / "o" / "paper" / "seed_1"
                                                       / "evaluate")
    assert _arg(runs.calls[0], "baselines") == "false"       # baselines.json kept them
    # another configuration in the same folder stops rather than mixing
    runs = FakeRuns()
    monkeypatch.setattr(gb, "run_logged", runs)
    monkeypatch.setattr(sys, "argv", ["gan_budget.py", *args[:2], "--minutes", "2.7", *args[4:]])
    with pytest.raises(SystemExit, match="another configuration"):
        gb.main()
    assert runs.calls == []


@pytest.fixture(scope="module")
def tiny_ae(tmp_path_factory) -> Path:
    """An untrained tiny autoencoder checkpoint, as a trainer writes one."""
    import lightning as L
    import torch

    from deepcad_lit.lit import CADAutoencoder
    from deepcad_lit.models import CADTransformer

    path = tmp_path_factory.mktemp("gan_budget_ae") / "ae.ckpt"
    torch.manual_seed(0)
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(CADAutoencoder(CADTransformer(
        d_model=32, n_heads=2, n_layers_enc=1, n_layers_dec=1, dim_ff=32, d_z=16,
        arg_embed_dim=8)))
    trainer.save_checkpoint(path)
    return path


@pytest.mark.slow
def test_two_rows_end_to_end_then_a_resume(tiny_ae, tmp_path):
    out = tmp_path / "out"
    tiny = "model.generator.d_hidden=16 model.critic.d_hidden=16"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "gan_budget.py"), "--ae", str(tiny_ae),
           "--minutes", "0.04", "--seeds", "1", "--data", "procedural", "--out", str(out),
           "--n-generated", "4", "--n-reference", "2",
           "--row", f"paper: {tiny}", "--row", f"release: model=latent_gan_release {tiny}",
           "--eval", "n_points=128", "--eval", "workers=1", "--eval", "progress=false",
           f"data.root={tmp_path / 'proc'}", "data.generate.n=48", "data.generate.workers=1",
           "data.stream.enabled=false", "logger=none", f"paths.cache_dir={tmp_path / 'cache'}"]
    env = dict(os.environ, OMP_NUM_THREADS="1")

    def run() -> tuple[dict, str]:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=3600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stdout

    line, stdout = run()
    assert list(line["rows"]) == ["paper", "release"]
    assert line["minutes"] == 0.04 and line["ae"] == str(tiny_ae) and line["data"] == "procedural"
    for name in ("paper", "release"):
        row = line["rows"][name]
        assert not row["failed"] and len(row["seeds"]) == 1
        s = row["seeds"][0]
        assert s["seed"] == 0 and s["iterations"] > 0 and s["critic_steps"] >= s["iterations"]
        assert 0 < s["minutes"] < 1                  # the fit's clock: the 0.04 min budget
        assert 0 <= s["valid_share"] <= 1 and 0 <= s["valid_share_strict"] <= s["valid_share"]
        assert 0 <= s["uniqueness"] <= 1
        assert row["median"]["iterations"] == s["iterations"] == row["min"]["iterations"]
        assert (out / name / "seed_0" / "result.json").is_file()
    assert line["rows"]["release"]["overrides"][0] == "model=latent_gan_release"
    assert set(line["baselines"]) == {"(a) uniform z, decoded", "(b) training models"}
    b = line["baselines"]["(b) training models"]
    assert b["valid_share"] == 1.0 and b["novelty"] == 0.0
    assert "| paper | " in stdout and "| (b) training models | " in stdout
    # only the first evaluation scored the baselines
    assert "baselines=true" in (out / "paper" / "seed_0" / "evaluate" / ".hydra"
                                / "overrides.yaml").read_text()
    assert "baselines=false" in (out / "release" / "seed_0" / "evaluate" / ".hydra"
                                 / "overrides.yaml").read_text()

    # a rerun keeps the finished seeds: no training, no scoring, no process
    ckpts = {n: Path(line["rows"][n]["seeds"][0]["checkpoint"]) for n in ("paper", "release")}
    mtimes = {n: p.stat().st_mtime_ns for n, p in ckpts.items()}
    again, stdout = run()
    assert {n: p.stat().st_mtime_ns for n, p in ckpts.items()} == mtimes
    assert "paper seed 0: done before" in stdout and "release seed 0: done before" in stdout
    assert not [ln for ln in stdout.splitlines() if ln.startswith("$ ")]
    assert again["rows"] == line["rows"] and again["baselines"] == line["baselines"]
