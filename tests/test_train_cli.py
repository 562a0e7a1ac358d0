"""``task=train`` and ``task=collect`` through the real configs: the six experiments of
Table 2, a joblib sweep through the CLI, DDP on two CPU processes (spawned, through the CLI,
and launched by torchrun), resuming, and the SLURM launcher's config. Data: 64 real models
of ../shared/data, packed into a temporary folder, or the project's procedural models."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf, open_dict

from deepcad_lit.cad import UsageError
from deepcad_lit.data.datamodule import CADDataModule
from deepcad_lit.lit import CADAutoencoder
from deepcad_lit.runs.records import METRICS_NAME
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


def small_recipe_run(data_root: Path) -> list[str]:
    """:func:`small_run` on the recipe's network (the release's, which Table 2's experiments
    train on through conf/experiment/main.yaml), small."""
    return [*(o for o in small_run(data_root) if not o.startswith("model=")), *TINY_RELEASE]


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
    """Each Table 2 experiment composes (its representation, augmentation, head) on the
    recipe's network (the release's; Alt-Regr with its regression head), trains a batch
    (fast_dev_run), tests, and writes metrics.json."""
    out = tmp_path_factory.getbasetemp() / "table2" / experiment
    cfg = compose_run([f"+experiment={experiment}", "trainer=fdr",
                       *small_recipe_run(data_root)], out)
    assert cfg.model.net._target_.startswith("deepcad_lit.models.release.")
    result = train.run(cfg)
    written = json.loads((out / METRICS_NAME).read_text())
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
    missing = [e for e in EXPERIMENTS if not (runs / e / METRICS_NAME).is_file()]
    for experiment in missing:                    # when run alone
        out = runs / experiment
        train.run(compose_run([f"+experiment={experiment}", "trainer=fdr",
                               *small_recipe_run(data_root)], out))
    # an evaluation of one run (task=evaluate_ae writes its own metrics.json) fills CD/invalid
    evaluation = runs / "ours" / "evaluate" / METRICS_NAME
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
    assert "| Ours (paper) | 99.36 | 97.47 | 0.787 | 3.30 | - | - |" in lines
    assert "| Alt-Regr (paper) | - | - | 2.142 | 4.32 | - | - |" in lines
    methods = names
    rows = {r["method"]: r for r in result["rows"]}
    for experiment, method in METHODS.items():
        written = json.loads((runs / experiment / METRICS_NAME).read_text())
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
    (runs / "0" / METRICS_NAME).write_text(json.dumps(
        {"method": "Ours", "metrics": {"val/acc_cmd": 0.9, "val/acc_param": 0.8}}))
    (runs / "1").mkdir()
    (runs / "1" / METRICS_NAME).write_text("{not json")
    cfg = compose_run(["task=collect", f"runs={runs}"], tmp_path / "out")
    result = collect.run(cfg)
    assert [r["method"] for r in result["rows"]] == ["Ours"]
    assert "| Ours | 90.00 | 80.00 | - | - | - | - |" in (runs / "table.md").read_text()
    with pytest.raises(Exception, match="runs"):
        collect.run(compose_run(["task=collect"], tmp_path / "out2"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="nothing to collect"):
        collect.collect(tmp_path / "empty")


#: the release's network (the recipe of the ablations), small
TINY_RELEASE = ["model=autoencoder_release", "model.net.d_model=64", "model.net.n_heads=4",
                "model.net.n_layers_enc=1", "model.net.n_layers_dec=1", "model.net.dim_ff=128",
                "model.net.d_z=64"]


def _job_folder(folder: Path, task: str, method: str | None = None) -> Path:
    """A folder as a Hydra job leaves it: .hydra/config.yaml (and hydra.yaml's choices)."""
    (folder / ".hydra").mkdir(parents=True)
    config = {"task_name": task, **({"method": method} if method else {}),
              "data": {"representation": "ours"}}
    (folder / ".hydra" / "config.yaml").write_text(json.dumps(config))    # JSON is YAML
    (folder / ".hydra" / "hydra.yaml").write_text(json.dumps(
        {"hydra": {"runtime": {"choices": {"experiment": "ablation_trans"}}}}))
    return folder


def test_collect_marks_failed_and_unfinished_runs(tmp_path):
    """A job folder with failed.json is a failed row with its reason; one of a training
    task with no metrics.json (killed) is a failed row too (named as task=train names a
    run: its method, else its experiment); a run
    that trained and then failed keeps its figures, marked failed; task=collect's own folder
    and other tasks' folders are no rows; the evaluation's figures over all models come
    through."""
    from deepcad_lit.run_status import write_failure
    runs = tmp_path / "runs"
    done = _job_folder(runs / "0", "equal_budget", "Ours")
    (done / METRICS_NAME).write_text(json.dumps(
        {"method": "Ours", "metrics": {"test/acc_cmd": 0.9, "test/acc_param": 0.8}}))
    (done / "evaluate_ae").mkdir()
    (done / "evaluate_ae" / METRICS_NAME).write_text(json.dumps(
        {"method": "Ours", "protocol": "release", "acc_cmd": 0.9, "acc_param": 0.8,
         "cd_median_x1e3": 50.0, "invalid_ratio": 0.25, "cd_median_all_x1e3": 80.5,
         "close_share": 0.125}))
    write_failure(_job_folder(runs / "1", "train", "Alt-Rel"), RuntimeError("out of | memory"),
                  "train", "Alt-Rel")
    _job_folder(runs / "2", "train", "Alt-Trans")         # killed: no result, no record
    _job_folder(runs / "5", "train")        # the same with no method: named as task=train
    half = _job_folder(runs / "3", "train", "Alt-ArcMid")
    (half / METRICS_NAME).write_text(json.dumps(
        {"method": "Alt-ArcMid", "metrics": {"test/acc_cmd": 0.7, "test/acc_param": 0.6}}))
    write_failure(half, KeyboardInterrupt(), "train", "Alt-ArcMid")
    _job_folder(runs / "collect", "collect")              # task=collect's own run folder
    _job_folder(runs / "4", "render")                     # a task that writes no metrics
    result = collect.collect(runs, tmp_path / "out")
    rows = {r["method"]: r for r in result["rows"]}
    assert set(rows) == {"Ours", "Alt-Rel", "Alt-Trans", "Alt-ArcMid", "ablation_trans"}
    assert rows["ablation_trans"]["status"] == "failed"        # its experiment's name
    assert rows["Ours"]["status"] == "ok" and rows["Ours"]["cd_median_all_x1e3"] == 80.5
    assert rows["Alt-Rel"]["reason"] == "RuntimeError: out of | memory"
    assert rows["Alt-Trans"]["status"] == "failed"
    assert rows["Alt-Trans"]["reason"].startswith("no metrics.json")
    assert rows["Alt-ArcMid"]["status"] == "failed" and rows["Alt-ArcMid"]["acc_cmd"] == 0.7
    lines = (tmp_path / "out" / "table.md").read_text().splitlines()
    assert "| Ours (release protocol) | 90.00 | 80.00 | 50.000 | 25.00 | 80.500 | 12.50 |" \
        in lines
    assert "| Alt-Rel (failed: RuntimeError: out of / memory) | - | - | - | - | - | - |" in lines
    assert any(line.startswith("| Alt-Trans (failed: no metrics.json") for line in lines)
    assert "| Alt-ArcMid (failed: KeyboardInterrupt) | 70.00 | 60.00 | - | - | - | - |" in lines
    assert all(len(line.split("|")) == 9 for line in lines)   # 7 cells a row, pipes escaped


def test_joblib_sweep_through_the_cli_then_collect(data_root, tmp_path):
    """``python -m deepcad_lit -m hydra/launcher=joblib +experiment=a,b,c``: three jobs, two
    at a time, each a run folder. With the ordinal targets asked of every method
    (model.ordinal_sigma=1.0 on the command line) Alt-Regr's run fails (regressed values
    have no levels: refused, not ignored) while Ours and Alt-Rel train: the sweep ends with
    that error, the failed job's folder holds failed.json, and collect shows Alt-Regr as a
    failed row with the reason, not as a missing one."""
    sweep = tmp_path / "sweep"
    proc = run_cli(["-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                    "+experiment=ours,ablation_rel,ablation_regr", "trainer=fdr",
                    *small_recipe_run(data_root), "model.ordinal_sigma=1.0",
                    "callbacks=none", f"hydra.sweep.dir={sweep}"],
                   cwd=tmp_path, debug=False)
    # the sweep ends with the failed job's error (joblib's processes send it back without
    # its cause, so it comes with Hydra's trace)
    assert proc.returncode != 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "ordinal_sigma is for quantised parameters" in proc.stderr
    # (rglob: a run folder is named after its overrides, so a path value nests it deeper)
    written = sorted(sweep.rglob(METRICS_NAME))
    assert len(written) == 2
    assert {json.loads(p.read_text())["method"] for p in written} == {"Ours", "Alt-Rel"}
    (failed,) = sweep.rglob("failed.json")
    record = json.loads(failed.read_text())
    assert (record["task"], record["method"], record["error"]) == ("train", "Alt-Regr",
                                                                   "ValueError")
    assert not (failed.parent / METRICS_NAME).exists()
    result = collect.collect(sweep)
    table = (sweep / "table.md").read_text().splitlines()
    assert table[0].endswith("| invalid % | median CD, all | close % |")
    names = [line.split("|")[1].strip() for line in table[2:]]
    assert names[:4] == ["Ours", "Ours (paper)", "Alt-Rel", "Alt-Rel (paper)"]
    assert names[4].startswith("Alt-Regr (failed: ValueError: ordinal_sigma is for "
                               "quantised parameters")
    assert names[5] == "Alt-Regr (paper)" and len(names) == 6
    failed_cells = [c.strip() for c in table[6].split("|")[2:-1]]
    assert failed_cells == ["-"] * 6                      # nothing invented for it
    status = {r["method"]: r["status"] for r in result["rows"]}
    assert status == {"Ours": "ok", "Alt-Rel": "ok", "Alt-Regr": "failed"}
    import csv as csv_module
    with open(sweep / "table.csv", newline="") as f:
        by_status = {r["status"]: r for r in csv_module.DictReader(f)}
    assert by_status["failed"]["reason"].startswith("ValueError: ordinal_sigma is for")
    assert Path(by_status["failed"]["run"]) == failed.parent


def test_table2_sweep_path_at_toy_size_then_collect(procedural_root, tmp_path):
    """The README's Table 2 command at toy size through the CLI: ``-m task=equal_budget
    hydra/launcher=basic seed=0 +experiment=ablation_regr``, the method that differs most
    from the recipe (a regression head on the release's network, no ordinal levers), two
    steps of the recipe's network, small; the run trains with the budget's schedule (no
    scheduler of the model's own in its checkpoint), is scored, and collect makes it an ok
    row with its CD beside the paper's."""
    sweep = tmp_path / "table2"
    cli(["-m", "task=equal_budget", "data=deepcad", f"data.root={procedural_root}",
         "budget=0.5", "hydra/launcher=basic", f"hydra.sweep.dir={sweep}", "seed=0",
         "+experiment=ablation_regr", *TINY_RELEASE, "data.batch_size=27",
         "data.num_workers=0", "trainer.max_epochs=1", "n_train_scored=0", "eval_workers=1",
         "logger=none", "threads=1"], cwd=tmp_path)
    (row,) = [json.loads(p.read_text()) for p in sweep.rglob("equal_budget.json")]
    assert (row["method"], row["seed"], row["steps"], row["budget"]) == ("Alt-Regr", 0, 2, 0.5)
    state = torch.load(row["best_checkpoint"], map_location="cpu", weights_only=True)
    assert state["lr_schedulers"] == []                  # the budget shapes the lr
    net = state["hyper_parameters"]["net_config"]
    assert (net["arch"], net["quantized"], net["arg_embed_init"]) == ("release", False,
                                                                      "normal")
    assert state["hyper_parameters"]["ordinal_sigma"] == 0.0
    result = collect.collect(sweep)
    (ours,) = result["rows"]
    assert (ours["method"], ours["status"]) == ("Alt-Regr", "ok")
    assert ours["cd_median_x1e3"] is not None or ours["invalid_ratio"] == 1.0
    table = (sweep / "table.md").read_text().splitlines()
    assert [line.split("|")[1].strip() for line in table[2:]] == [
        "Alt-Regr (release protocol)", "Alt-Regr (paper)"]


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_ddp_on_two_cpu_processes_agrees_with_one(data_root, tmp_path, precision):
    """trainer=ddp_sim: 2 spawned processes (gloo) train; the validation ACC they report
    together is the one a single process computes for the same weights on the same data, in
    the same precision (bf16 is emulated on a CPU without bf16 units, with bf16's rounding;
    ``auto`` would pick by the machine, which is why both sides name it)."""
    out = tmp_path / "ddp"
    cfg = compose_run(["trainer=ddp_sim", "trainer.max_epochs=1", *small_run(data_root),
                       f"trainer.precision={precision}", "callbacks=model_checkpoint",
                       "callbacks.model_checkpoint.save_top_k=0", "test=false"], out)
    result = train.run(cfg)
    assert result["global_step"] == 2                          # 64 models / 2 ranks / 16
    last = out / "checkpoints" / "last.ckpt"
    assert last.is_file()
    model = CADAutoencoder.load_from_checkpoint(last, map_location="cpu")
    dm = CADDataModule(root=str(data_root), batch_size=16, num_workers=0, seed=cfg.seed)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, precision=precision)
    (single,) = trainer.validate(model, datamodule=dm, verbose=False)
    for name in ("val/acc_cmd", "val/acc_param"):
        assert result["metrics"][name] == pytest.approx(single[name], abs=1e-9), name
    assert result["metrics"]["val/loss"] == pytest.approx(single["val/loss"], rel=0.05)


def single_process_test(ckpt: str | Path, data_root: Path, batch_size: int) -> dict:
    """Lightning's test of ``ckpt`` in this process, on one device, of ``data_root``'s test
    split: the figures a distributed run's test must equal."""
    model = CADAutoencoder.load_from_checkpoint(ckpt, map_location="cpu")
    dm = CADDataModule(root=str(data_root), batch_size=batch_size, num_workers=0, seed=0)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False)
    (single,) = trainer.test(model, datamodule=dm, verbose=False)
    return single


TEST_ACC = ("test/acc_cmd", "test/acc_param", "test/acc_cmd_strict", "test/acc_param_strict")


def check_distributed_run(run: Path, data_root: Path, batch_size: int) -> dict:
    """What a distributed ``task=train`` run must have written: ``metrics.json`` with the
    test's ACC equal to a single process's test of the same checkpoint, and a CSV log that
    reads back with every logged key and the test's row. Returns metrics.json."""
    written = json.loads((run / METRICS_NAME).read_text())
    metrics, best = written["metrics"], written["best_checkpoint"]
    assert best and Path(best).is_file() and Path(best).parent == run / "checkpoints"
    single = single_process_test(best, data_root, batch_size)
    for name in TEST_ACC:
        assert metrics[name] == pytest.approx(single[name], abs=1e-9), name
    # the loss is a mean of batch means (the batches differ), but counted over every model
    # once: Lightning's integer mean of the counts made it 3/2 of this on 2 + 1 test models
    assert metrics["test/loss"] == pytest.approx(single["test/loss"], rel=0.05)
    import csv
    with open(run / "csv" / "metrics.csv", newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header, rows = set(reader.fieldnames), list(reader)
    logged = {k for k in metrics if not k.endswith("_step")}
    missing = [k for k in logged if k not in header and f"{k}_epoch" not in header]
    assert not missing, (missing, sorted(header))
    test_rows = [r for r in rows if r["test/acc_cmd"]]
    assert len(test_rows) == 1
    assert float(test_rows[0]["test/acc_cmd"]) == pytest.approx(metrics["test/acc_cmd"])
    assert any(r["val/acc_param"] for r in rows) and any(r["train/loss_step"] for r in rows)
    return written


def test_ddp_sim_through_the_cli_ends_as_one_process_does(procedural_root, tmp_path):
    """``trainer=ddp_sim`` with the default loggers, callbacks and test=true: the
    fit in 2 spawned processes, the test of its best checkpoint in 2 more, on a test split
    of 3 models (so 2 processes cannot share it evenly: none may count one twice), within a
    budget (the processes agree on the clock). Its test ACC is one process's test of that
    checkpoint, its CSV log has the fit's and the test's rows, its TensorBoard log reads."""
    run = tmp_path / "run"
    cli([*tiny_run(procedural_root), "trainer=ddp_sim", "trainer.max_epochs=2", "budget=30",
         "trainer.log_every_n_steps=1", f"hydra.run.dir={run}"], timeout=300)
    written = check_distributed_run(run, procedural_root, batch_size=4)
    assert written["global_step"] == 14                         # 54 models / 2 / 4, 2 epochs
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    events = EventAccumulator(str(run / "tensorboard")).Reload()
    assert {"test/acc_cmd", "val/acc_param", "train/loss_step"} <= set(events.Tags()["scalars"])


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_torchrun_two_processes_write_one_run(procedural_root, tmp_path):
    """``torchrun --nproc_per_node 2 -m deepcad_lit task=train trainer=ddp`` (DDP proper, gloo
    on the CPU), as the README gives it: the processes name one run folder (no
    hydra.run.dir given), rank 0 writes each file once, the test ACC is one process's."""
    logs = tmp_path / "logs"
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
         f"--master_port={free_port()}", "-m", "deepcad_lit", *tiny_run(procedural_root),
         "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.max_epochs=1",
         "trainer.log_every_n_steps=1", f"paths.log_dir={logs}"],
        cwd=ROOT, env=cli_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    runs = list((logs / "train" / "runs").iterdir())
    assert len(runs) == 1, runs
    run = runs[0]
    written = check_distributed_run(run, procedural_root, batch_size=4)
    assert written["global_step"] == 7                          # 54 models / 2 / 4
    files = [p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file()]
    for path in ("metrics.json", "csv/metrics.csv", ".hydra/config.yaml",
                 "checkpoints/last.ckpt", "__main__.log", "rank1.log"):
        assert path in files, (path, sorted(files))
    assert len(list(logs.rglob("metrics.json"))) == 1
    assert sorted(p.name for p in run.iterdir() if p.name.startswith(".")) == [".hydra"]
    writers = {f.rsplit(".", 2)[-2] for f in files if "tfevents" in f}   # ...HOST.PID.N
    assert len(writers) == 1                                   # one process wrote them
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in (run / "rank1.log").read_text()


def test_torchrun_processes_agree_only_under_torchrun():
    """Outside torchrun, or in a multirun, nothing is added; a run folder given by the
    command is kept (rank > 0 still writes no .hydra/ and its own log); a torchrun whose
    processes share no store is told to name the folder."""
    from deepcad_lit.__main__ import RUN_STAMP_ENV, torchrun_processes_agree
    assert torchrun_processes_agree(["task=train"], {"WORLD_SIZE": "2"}) == []
    torchrun = {"TORCHELASTIC_RUN_ID": "none", "WORLD_SIZE": "2", "RANK": "1"}
    assert torchrun_processes_agree(["-m", "task=train"], dict(torchrun)) == []
    environ = dict(torchrun)
    assert torchrun_processes_agree(["hydra.run.dir=/x"], environ) == [
        "hydra.output_subdir=null", "hydra.job.name=rank1"]
    assert RUN_STAMP_ENV not in environ
    with pytest.raises(UsageError, match="hydra.run.dir=DIR"):
        torchrun_processes_agree([], {**torchrun, "TORCHELASTIC_USE_AGENT_STORE": "False"})


@pytest.mark.parametrize("trainer,environ,found", [
    ({"strategy": "ddp_spawn", "devices": 2}, {}, "trainer.strategy=ddp_spawn"),
    ({"strategy": "auto", "devices": 1}, {"WORLD_SIZE": "2"}, "2 processes (WORLD_SIZE=2"),
    ({"devices": [0, 1]}, {}, "trainer.devices=[0, 1]"),
    ({"devices": 1, "num_nodes": 2}, {}, "trainer.num_nodes=2"),
    ({"strategy": "auto", "devices": 1, "num_nodes": 1}, {"WORLD_SIZE": "1"}, None)])
def test_distributed_request(trainer, environ, found):
    got = train.distributed_request(trainer, environ)
    assert got == found if found is None else got.startswith(found)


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
    assert cfg.trainer.strategy._target_ == "deepcad_lit.lit.strategies.DDPStrategy"
    assert cfg.trainer.num_nodes == 2


@pytest.mark.parametrize("preset,key,value", [
    ("cpu", "accelerator", "cpu"), ("gpu", "accelerator", "gpu"),
    ("ddp", "strategy._target_", "deepcad_lit.lit.strategies.DDPStrategy"),
    ("ddp_sim", "strategy.start_method", "spawn"), ("ddp_sim", "devices", 2), ("fdr", "fast_dev_run", True), ("overfit", "overfit_batches", 3),
    ("limit", "limit_train_batches", 0.2)])
def test_trainer_presets(preset, key, value, tmp_path):
    cfg = compose_run(["task=train", f"trainer={preset}"], tmp_path)
    assert OmegaConf.select(cfg.trainer, key) == value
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
