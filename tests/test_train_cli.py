"""``task=train`` and ``task=collect`` through the real configs: the six experiments of
Table 2, a joblib sweep through the CLI, DDP on two CPU processes, resuming, and the SLURM
launcher's config. Data: 64 real models of ../shared/data, packed into a temporary folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from deepcad_lit.cad import UsageError
from deepcad_lit.data.datamodule import CADDataModule
from deepcad_lit.lit import CADAutoencoder
from deepcad_lit.tasks import collect, train

from test_lit_autoencoder import write_real_dataset

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
EXPERIMENTS = ("ours", "ours_aug", "ablation_rel", "ablation_trans", "ablation_arcmid",
               "ablation_regr")
METHODS = {"ours": "Ours", "ours_aug": "Ours+Aug", "ablation_rel": "Alt-Rel",
           "ablation_trans": "Alt-Trans", "ablation_arcmid": "Alt-ArcMid",
           "ablation_regr": "Alt-Regr"}


@pytest.fixture(scope="module")
def data_root(deepcad_json_dir, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("real64")
    write_real_dataset(deepcad_json_dir, root, 64)
    return root


def small_run(data_root: Path) -> list[str]:
    """Overrides for a small run on the 64 real models."""
    return ["task=train", "data=deepcad", f"data.root={data_root}", "data.batch_size=16",
            "data.num_workers=0", "model=autoencoder_tiny", "logger=none"]


def compose_run(overrides: list[str], output_dir: Path) -> DictConfig:
    """The config ``python -m deepcad_lit <overrides>`` would run, with its output in
    ``output_dir``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        cfg.paths.output_dir = str(output_dir)
        cfg.paths.log_dir = str(output_dir.parent)
    return cfg


def cli_env(debug: bool = True) -> dict[str, str]:
    """The environment of a CLI subprocess: this checkout as the project root; ``debug``:
    HYDRA_FULL_ERROR=1 (full traces), else without it (what a user sees)."""
    env = {**os.environ, "DEEPCAD_ROOT": str(ROOT)}
    env.pop("HYDRA_FULL_ERROR", None)
    if debug:
        env["HYDRA_FULL_ERROR"] = "1"
    return env


def run_cli(args: list[str], cwd: Path = ROOT, timeout: int = 600,
            debug: bool = True) -> subprocess.CompletedProcess:
    """``python -m deepcad_lit <args>`` in a subprocess, whatever its exit status."""
    return subprocess.run([sys.executable, "-m", "deepcad_lit", *args], cwd=cwd,
                          env=cli_env(debug), capture_output=True, text=True, timeout=timeout)


def cli(args: list[str], cwd: Path = ROOT, timeout: int = 600) -> subprocess.CompletedProcess:
    """:func:`run_cli` that must succeed."""
    proc = run_cli(args, cwd, timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def make_procedural(root: Path, n: int) -> Path:
    """``n`` models of the project's own generator in ``root`` (cad_json/, cad_vec/, a 90/5/5
    split, vectors.h5): data that needs nothing from ../shared."""
    from deepcad_lit.data.convert import pack_tree
    from deepcad_lit.data.procedural import generate_dataset
    generate_dataset(root, n, seed=0, workers=1)
    pack_tree(root)
    return root


@pytest.fixture(scope="session")
def procedural_root(tmp_path_factory) -> Path:
    """60 procedural models (54 / 3 / 3), made once per test session."""
    return make_procedural(tmp_path_factory.mktemp("procedural60"), 60)


def tiny_run(data_root: Path) -> list[str]:
    """Overrides for a few real steps of the tiny model on ``data_root`` (a deepcad-layout
    folder), batches of 4, no loader workers."""
    return ["task=train", "data=deepcad", f"data.root={data_root}", "data.batch_size=4",
            "data.num_workers=0", "model=autoencoder_tiny"]


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_trains_and_writes_its_metrics(experiment, data_root, tmp_path_factory):
    """Each Table 2 experiment composes (its representation, augmentation, head), trains a
    batch (fast_dev_run), tests, and writes metrics.json."""
    out = tmp_path_factory.getbasetemp() / "table2" / experiment
    cfg = compose_run([f"+experiment={experiment}", "trainer=fdr", *small_run(data_root)], out)
    result = train.run(cfg)
    written = json.loads((out / train.METRICS_NAME).read_text())
    assert written == json.loads(json.dumps(result))
    assert written["method"] == METHODS[experiment]
    assert written["representation"] == cfg.data.representation
    assert written["augment"] == (experiment == "ours_aug")
    assert written["global_step"] == 1
    metrics = written["metrics"]
    assert 0 <= metrics["test/acc_cmd"] <= 1
    assert metrics["test/loss"] > 0
    assert written["parameters"] > 0


def test_collect_builds_table_2(data_root, tmp_path_factory, tmp_path):
    runs = tmp_path_factory.getbasetemp() / "table2"
    missing = [e for e in EXPERIMENTS if not (runs / e / train.METRICS_NAME).is_file()]
    for experiment in missing:                    # when run alone
        out = runs / experiment
        train.run(compose_run([f"+experiment={experiment}", "trainer=fdr",
                               *small_run(data_root)], out))
    # an evaluation of one run (task=evaluate_ae writes its own metrics.json) fills CD/invalid
    evaluation = runs / "ours" / "evaluate" / train.METRICS_NAME
    evaluation.parent.mkdir(exist_ok=True)
    evaluation.write_text(json.dumps({"method": "Ours", "acc_cmd": 0.5, "acc_param": 0.5,
                                      "cd_median_x1e3": 0.787, "invalid_ratio": 0.033}))
    result = collect.collect(runs, tmp_path)
    lines = (tmp_path / "table.md").read_text().splitlines()
    assert lines[0].startswith("| method | ACC_cmd | ACC_param | median CD")
    names = [line.split("|")[1].strip() for line in lines[2:]]
    # each method's line, then the paper's Table 2 line of that method
    assert names == [n for m in ["Ours+Aug", "Ours", "Alt-ArcMid", "Alt-Trans", "Alt-Rel",
                                 "Alt-Regr"] for n in (m, f"{m} (paper)")]
    assert "| Ours (paper) | 99.36 | 97.47 | 0.787 | 3.30 |" in lines
    assert "| Alt-Regr (paper) | - | - | 2.142 | 4.32 |" in lines
    methods = names
    rows = {r["method"]: r for r in result["rows"]}
    for experiment, method in METHODS.items():
        written = json.loads((runs / experiment / train.METRICS_NAME).read_text())
        assert rows[method]["acc_cmd"] == written["metrics"]["test/acc_cmd"]
        cells = [c.strip() for c in lines[2 + methods.index(method)].split("|")[1:-1]]
        assert cells[1] == f"{100 * written['metrics']['test/acc_cmd']:.2f}"
        if method != "Ours":
            assert cells[3] == cells[4] == "-"     # no evaluation: nothing invented
    ours = [c.strip() for c in lines[2 + methods.index("Ours")].split("|")[1:-1]]
    assert ours[3] == "0.787" and ours[4] == "3.30"
    assert rows["Ours"]["acc_cmd"] != 0.5          # the run's own test ACC comes first
    csv_lines = (tmp_path / "table.csv").read_text().splitlines()
    assert csv_lines[0].startswith("method,ACC_cmd,ACC_param,median CD")
    assert len(csv_lines) == 1 + len(EXPERIMENTS)


def test_collect_task_through_its_config(tmp_path):
    """``task=collect runs=DIR`` composes and runs; runs is mandatory; an unreadable
    metrics file is skipped, a folder without any is an error."""
    runs = tmp_path / "runs"
    (runs / "0").mkdir(parents=True)
    (runs / "0" / train.METRICS_NAME).write_text(json.dumps(
        {"method": "Ours", "metrics": {"val/acc_cmd": 0.9, "val/acc_param": 0.8}}))
    (runs / "1").mkdir()
    (runs / "1" / train.METRICS_NAME).write_text("{not json")
    cfg = compose_run(["task=collect", f"runs={runs}"], tmp_path / "out")
    result = collect.run(cfg)
    assert [r["method"] for r in result["rows"]] == ["Ours"]
    assert "| Ours | 90.00 | 80.00 | - | - |" in (runs / "table.md").read_text()
    with pytest.raises(Exception, match="runs"):
        collect.run(compose_run(["task=collect"], tmp_path / "out2"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="nothing to collect"):
        collect.collect(tmp_path / "empty")


def test_joblib_sweep_through_the_cli_then_collect(data_root, tmp_path):
    """``python -m deepcad_lit -m hydra/launcher=joblib +experiment=a,b``: two jobs in
    parallel, each a run folder with metrics.json; collect tabulates them."""
    sweep = tmp_path / "sweep"
    cli(["-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
         "+experiment=ours,ablation_rel", "trainer=fdr", *small_run(data_root),
         "callbacks=none", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    # (rglob: a run folder is named after its overrides, so a path value nests it deeper)
    written = sorted(sweep.rglob(train.METRICS_NAME))
    assert len(written) == 2
    assert {json.loads(p.read_text())["method"] for p in written} == {"Ours", "Alt-Rel"}
    collect.collect(sweep)
    table = (sweep / "table.md").read_text().splitlines()
    assert [line.split("|")[1].strip() for line in table[2:]] == ["Ours", "Ours (paper)",
                                                                   "Alt-Rel", "Alt-Rel (paper)"]


def test_ddp_on_two_cpu_processes_agrees_with_one(data_root, tmp_path):
    """trainer=ddp_sim: 2 spawned processes (gloo) train; the validation ACC they report
    together is the one a single process computes for the same weights on the same data."""
    out = tmp_path / "ddp"
    cfg = compose_run(["trainer=ddp_sim", "trainer.max_epochs=1", *small_run(data_root),
                       "callbacks=model_checkpoint", "callbacks.model_checkpoint.save_top_k=0",
                       "test=false"], out)
    result = train.run(cfg)
    assert result["global_step"] == 2                          # 64 models / 2 ranks / 16
    last = out / "checkpoints" / "last.ckpt"
    assert last.is_file()
    model = CADAutoencoder.load_from_checkpoint(last, map_location="cpu")
    dm = CADDataModule(root=str(data_root), batch_size=16, num_workers=0, seed=cfg.seed)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False)
    (single,) = trainer.validate(model, datamodule=dm, verbose=False)
    for name in ("val/acc_cmd", "val/acc_param"):
        assert result["metrics"][name] == pytest.approx(single[name], abs=1e-9), name
    assert result["metrics"]["val/loss"] == pytest.approx(single["val/loss"], rel=0.05)


def test_resume_from_a_checkpoint(data_root, tmp_path):
    """ckpt_path resumes: the second run continues the first one's steps; with train=false
    it is tested as it is."""
    first = tmp_path / "first"
    overrides = [*small_run(data_root), "callbacks=model_checkpoint", "test=false",
                 "data.max_train=32", "data.max_val=16"]
    result = train.run(compose_run([*overrides, "trainer.max_epochs=1"], first))
    assert result["global_step"] == 2
    last = first / "checkpoints" / "last.ckpt"
    resumed = train.run(compose_run([*overrides, "trainer.max_epochs=2",
                                     f"ckpt_path={last}"], tmp_path / "second"))
    assert resumed["global_step"] == 4
    assert resumed["epochs"] == 2
    # +train=false: test the checkpoint only
    tested = train.run(compose_run([*overrides, "+train=false", "test=true",
                                    f"ckpt_path={last}"], tmp_path / "test_only"))
    assert tested["best_checkpoint"] == str(last) and tested["global_step"] == 2
    assert 0 <= tested["metrics"]["test/acc_cmd"] <= 1
    assert not any(k.startswith("train/") for k in tested["metrics"])
    with pytest.raises(UsageError, match="ckpt_path"):
        train.run(compose_run([*overrides, f"ckpt_path={tmp_path / 'nope.ckpt'}"],
                              tmp_path / "third"))
    # ckpt_path=last: the newest last.ckpt of the task's runs under paths.log_dir
    runs = tmp_path / "logs" / "train" / "runs"
    for name, mtime in (("older", 1_000_000), ("newer", 2_000_000)):
        (runs / name / "checkpoints").mkdir(parents=True)
        target = runs / name / "checkpoints" / "last.ckpt"
        target.write_bytes(last.read_bytes())
        os.utime(target, (mtime, mtime))
    cfg = compose_run(["task=train", "ckpt_path=last"], tmp_path / "fourth")
    with open_dict(cfg):
        cfg.paths.log_dir = str(tmp_path / "logs")
    assert train.resume_checkpoint(cfg) == str(runs / "newer" / "checkpoints" / "last.ckpt")
    # a last.ckpt cut short (a kill while it was written): the newest readable one beside it
    newer = runs / "newer" / "checkpoints"
    (newer / "epoch_0000.ckpt").write_bytes(last.read_bytes())
    (newer / "last.ckpt").write_bytes(last.read_bytes()[:1000])
    assert train.resume_checkpoint(cfg) == str(newer / "epoch_0000.ckpt")
    with open_dict(cfg):
        cfg.paths.log_dir = str(tmp_path / "no_logs")
    with pytest.raises(UsageError, match="ckpt_path=last: no last.ckpt"):
        train.resume_checkpoint(cfg)


def test_slurm_launcher_composes(data_root, tmp_path):
    cfg = compose_run(["task=train", "hydra/launcher=submitit_slurm", "trainer=ddp",
                       "trainer.devices=4", "trainer.num_nodes=2", "+experiment=ours"], tmp_path)
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("submitit_launcher.SlurmLauncher")
    assert (launcher.tasks_per_node, launcher.gpus_per_node, launcher.nodes) == (4, 4, 2)
    assert cfg.trainer.strategy == "ddp" and cfg.trainer.num_nodes == 2


@pytest.mark.parametrize("preset,key,value", [
    ("cpu", "accelerator", "cpu"), ("gpu", "accelerator", "gpu"), ("ddp", "strategy", "ddp"),
    ("ddp_sim", "devices", 2), ("fdr", "fast_dev_run", True), ("overfit", "overfit_batches", 3),
    ("limit", "limit_train_batches", 0.2)])
def test_trainer_presets(preset, key, value, tmp_path):
    cfg = compose_run(["task=train", f"trainer={preset}"], tmp_path)
    assert cfg.trainer[key] == value
    assert cfg.trainer.gradient_clip_val == 1.0


def test_paper_configuration_composes(tmp_path):
    """The default model is the release's network at the paper's sizes (model=autoencoder,
    the paper's reading, embeds each parameter to 256); the default optimizer Adam 1e-3 with
    2000 warm-up steps; the default data batch 512 (task=train: the main job sizes its own
    run)."""
    cfg = compose_run(["task=train"], tmp_path)
    net = cfg.model.net
    assert net._target_.startswith("deepcad_lit.models.release.ReleaseCADTransformer")
    assert (net.d_model, net.n_heads, net.n_layers_enc, net.n_layers_dec, net.dim_ff,
            net.dropout, net.attn_dropout, net.d_z, net.arg_embed_dim) == \
        (256, 8, 4, 4, 512, 0.1, 0.1, 256, 64)
    paper = compose_run(["task=train", "model=autoencoder"], tmp_path).model.net
    assert paper._target_.startswith("deepcad_lit.models.autoencoder.CADTransformer")
    assert (paper.d_model, paper.arg_embed_dim, paper.attn_dropout) == (256, 256, 0.0)
    assert cfg.model.optimizer.lr == 1e-3 and cfg.model.scheduler.total_iters == 2000
    assert cfg.model.beta == 2.0
    assert cfg.data.batch_size == 512
    assert cfg.callbacks.model_checkpoint.monitor == "val/acc_param"
    assert set(cfg.logger) == {"tensorboard", "csv"}
