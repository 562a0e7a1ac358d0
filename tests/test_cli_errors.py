"""The errors a user meets, through the real CLI: each prints ``error: ...`` and ``fix: ...``
on stderr, no stack trace, and exits with status 2; a batch job with one bad input file
names it and finishes. ``HYDRA_FULL_ERROR=1`` keeps the full trace for developers.

Data: the project's procedural generator and a checkpoint of an untrained tiny network,
made here (nothing from ../shared)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from test_train_cli import procedural_root, run_cli, tiny_run  # noqa: F401 (fixture)
from conftest import tiny_autoencoder_ckpt


def user_error(args: list[str], cwd: Path | None = None) -> tuple[str, str]:
    """Run the CLI as a user would (no HYDRA_FULL_ERROR); it must fail with a usage error.
    Returns (the error line's text, the fix line's text)."""
    proc = run_cli(args, debug=False, timeout=300, **({"cwd": cwd} if cwd else {}))
    err = proc.stderr
    assert proc.returncode == 2, f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{err[-3000:]}"
    assert "Traceback" not in err and "Traceback" not in proc.stdout, err
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    fixes = [line for line in lines if line.startswith("fix: ")]
    assert len(errors) == 1 and len(fixes) == 1, err
    assert lines[-2:] == [errors[0], fixes[0]], err      # the last thing printed
    return errors[0][len("error: "):], fixes[0][len("fix: "):]


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory) -> Path:
    """A checkpoint of an untrained tiny network (representation ``ours``), as a trainer
    writes it."""
    return tiny_autoencoder_ckpt(tmp_path_factory.mktemp("ckpt") / "tiny.ckpt")


def test_no_data_at_data_root(tmp_path):
    empty = tmp_path / "data"
    empty.mkdir()
    error, fix = user_error([*tiny_run(empty), f"hydra.run.dir={tmp_path / 'run'}"])
    assert error == f"no data at {empty} (the folder has no vectors.h5, no cad_vec/)"
    assert "data.tar" in fix and f"task=convert source=JSON_DIR out={empty}" in fix


def test_a_failed_job_leaves_why_in_its_folder(tmp_path):
    """A job that raises writes failed.json into its run folder (task=collect shows such a
    run as failed); a new attempt in the same folder that succeeds removes it."""
    run = tmp_path / "run"
    error, _ = user_error(["task=collect", f"runs={tmp_path / 'nothing'}",
                           f"hydra.run.dir={run}"])
    record = json.loads((run / "failed.json").read_text())
    assert (record["task"], record["error"]) == ("collect", "FileNotFoundError")
    assert record["message"] == error == f"runs folder {tmp_path / 'nothing'} does not exist"
    runs = tmp_path / "runs" / "0"
    runs.mkdir(parents=True)
    (runs / "metrics.json").write_text(json.dumps({"method": "Ours", "metrics": {}}))
    proc = run_cli(["task=collect", f"runs={runs.parent}", f"hydra.run.dir={run}"],
                   timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not (run / "failed.json").exists()


def test_no_split_file(procedural_root, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(procedural_root / "cad_vec", root / "cad_vec")
    error, fix = user_error([*tiny_run(root), f"hydra.run.dir={tmp_path / 'run'}"])
    assert error == f"no split file {root / 'train_val_test_split.json'}"
    assert "data.split_file=PATH" in fix


def test_full_trace_for_developers(tmp_path):
    args = ["task=convert", f"source={tmp_path / 'nothing'}", f"out={tmp_path / 'out'}",
            f"hydra.run.dir={tmp_path / 'run'}"]
    error, _ = user_error(args)
    assert error == f"source {tmp_path / 'nothing'} does not exist"
    proc = run_cli(args, debug=True, timeout=300)          # HYDRA_FULL_ERROR=1
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr and "UsageError: source" in proc.stderr


@pytest.mark.parametrize("args,error,fix", [
    (["task=nope"], "there is no task 'nope' (no conf/task/nope.yaml)", "task=NAME with NAME "
     "one of: "),
    (["+experiment=nope"], "there is no experiment 'nope'", "+experiment=NAME with NAME one of: "),
    (["data=nope"], "there is no data 'nope'", "data=NAME with NAME one of: "),
    (["task=train", "trainer.max_epoch=3"], "unknown setting 'trainer.max_epoch': trainer has "
     "no key 'max_epoch'", "add it as a new key with +trainer.max_epoch=3"),
    (["task=train", "trainer.max_epochs=["], "cannot read the override 'trainer.max_epochs=['",
     "write overrides as key=value"),
    (["task=convert"], "task=convert needs a value for 'source'", "add source=... to the command"),
    (["task=evaluate_ae", "predictions=.", "gt_json=/no/such/dir"],
     "gt_json=/no/such/dir is not a folder", "gt_points=vec"),
])
def test_unknown_names_and_missing_values(args, error, fix, tmp_path):
    got_error, got_fix = user_error([*args, f"hydra.run.dir={tmp_path}"])
    assert got_error.startswith(error), got_error
    assert fix in got_fix, got_fix
    if "one of" in fix:                   # the options are named
        expected = {"task": "train", "+experiment": "ours", "data": "procedural"}
        assert expected[args[0].split("=")[0]] in got_fix.split("one of: ")[1].split(", ")


def test_gpu_trainer_without_a_gpu(procedural_root, tmp_path):
    import torch
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    error, fix = user_error([*tiny_run(procedural_root), "trainer=gpu",
                             f"hydra.run.dir={tmp_path}"])
    assert "sees no GPU" in error and "trainer=cpu" in fix


def test_checkpoint_of_another_representation(procedural_root, tiny_ckpt, tmp_path):
    error, fix = user_error(["task=reconstruct", f"ckpt={tiny_ckpt}", "data=deepcad",
                             f"data.root={procedural_root}", "data.num_workers=0",
                             "data.representation=rel", f"hydra.run.dir={tmp_path}"])
    assert error == "the checkpoint's representation 'ours' is not the data's 'rel'"
    assert fix.startswith("data.representation=ours")


def test_checkpoint_of_another_model_size(procedural_root, tiny_ckpt, tmp_path):
    """Resuming a tiny network's checkpoint with the paper-size model config."""
    error, fix = user_error(["task=train", "data=deepcad", f"data.root={procedural_root}",
                             "data.num_workers=0", f"ckpt_path={tiny_ckpt}",
                             f"hydra.run.dir={tmp_path}"])
    assert error.startswith(f"checkpoint {tiny_ckpt} is of another network size: ")
    assert "d_model 32 (this run: 256)" in error
    assert "start a new run without ckpt_path" in fix


def test_file_that_is_not_a_checkpoint(procedural_root, tmp_path):
    fake = tmp_path / "fake.ckpt"
    fake.write_text("not a checkpoint")
    error, fix = user_error(["task=reconstruct", f"ckpt={fake}", "data=deepcad",
                             f"data.root={procedural_root}", "data.num_workers=0",
                             f"hydra.run.dir={tmp_path / 'run'}"])
    assert error.startswith(f"ckpt={fake} is not a checkpoint (not a file torch writes")
    assert "task=train" in fix


def test_convert_a_folder_with_one_bad_json(procedural_root, tmp_path):
    """A batch: the file that does not parse is skipped and named; the rest convert."""
    source = tmp_path / "json"
    good = sorted((procedural_root / "cad_json").rglob("*.json"))[:3]
    for path in good:
        (source / path.parent.name).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, source / path.parent.name / path.name)
    bad = source / "0000" / "00009999.json"
    bad.write_text('{"entities": {"a": ')                   # truncated
    out = tmp_path / "out"
    proc = run_cli(["task=convert", f"source={source}", f"out={out}", "workers=1",
                    "progress=false", f"hydra.run.dir={tmp_path / 'run'}"], debug=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["converted"] == 3 and report["skipped"] == 1
    assert report["reasons"]["0000/00009999"].startswith("cannot read JSON")
    assert "0000/00009999" in proc.stdout                  # named on the console
    assert len((out / "ids.txt").read_text().split()) == 3


def test_convert_one_bad_json_file(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("[1, 2")
    error, fix = user_error(["task=convert", f"source={bad}", f"out={tmp_path / 'out'}",
                             f"hydra.run.dir={tmp_path / 'run'}"])
    assert error.startswith(f"{bad}: cannot read JSON")
    assert fix


def test_evaluate_with_a_corrupt_result_file(procedural_root, tmp_path):
    """A result file that does not parse is named, counted invalid, and the run completes."""
    from deepcad_lit.cad import read_vec
    from deepcad_lit.data.results import write_prediction

    predictions = tmp_path / "predictions"
    vec_files = sorted((procedural_root / "cad_vec").rglob("*.h5"))[:2]
    for path in vec_files:
        vec = read_vec(path)
        write_prediction(predictions, f"{path.parent.name}/{path.stem}", vec, vec)
    corrupt = predictions / "broken_result.h5"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n truncated")
    run_dir = tmp_path / "run"
    proc = run_cli(["task=evaluate_ae", f"predictions={predictions}", "gt_points=vec",
                    "workers=1", "progress=false", "cache_dir=null",
                    f"hydra.run.dir={run_dir}"], debug=False, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(corrupt) in proc.stdout + proc.stderr
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["models"] == 3 and metrics["unreadable_files"] == 1
    assert metrics["invalid"] == 1 and metrics["acc_cmd"] == 1.0



ONE_PROCESS = {   # task: (what else it needs, the start of its fix)
    "main": ([], "train the autoencoder distributed: python -m deepcad_lit task=train "
                 "+experiment=main budget=5.4 model.scheduler=null "),
    "train_lgan": (["ae_ckpt=AE.ckpt"], "run it on one process, without the trainer overrides: "
                                       "python -m deepcad_lit task=train_lgan "),
    "train_pc2cad": (["ae_ckpt=AE.ckpt"], "run it on one process, without the trainer "
                                         "overrides: python -m deepcad_lit task=train_pc2cad "),
    "equal_budget": (["budget=3"], "the same on one process: python -m deepcad_lit "
                                   "task=equal_budget "),
}


def test_the_main_job_under_ddp_sim(procedural_root, tmp_path):
    """``python -m deepcad_lit trainer=ddp_sim``: the main job trains on one process after
    its autoencoder, so it refuses at once (nothing trained, no data read), and the fix says
    what to run: its autoencoder by task=train with its recipe and budget and this command's
    options, then the rest of the job on one process from that checkpoint."""
    import time
    data = ["data=deepcad", f"data.root={procedural_root}", "data.num_workers=0"]
    t0 = time.perf_counter()
    error, fix = user_error(["trainer=ddp_sim", *data, f"hydra.run.dir={tmp_path}"])
    assert time.perf_counter() - t0 < 60
    assert error == ("task=main runs on one process (after the autoencoder it scores, draws "
                     "and trains the latent GAN in this process); this run asks for "
                     "trainer.strategy=ddp_spawn")
    assert fix.startswith(ONE_PROCESS["main"][1]), fix
    train_cmd, rest = fix.split("; then the rest of the job on one process", 1)
    assert train_cmd.endswith(" ".join(["trainer=ddp_sim", *data]))
    assert rest.endswith("python -m deepcad_lit " + " ".join(
        [*data, "ckpt_path=RUN/checkpoints/BEST.ckpt", "+train=false"]))
    assert not {"checkpoints", "csv", "tensorboard", "metrics.json"} & {
        p.name for p in tmp_path.iterdir()}


@pytest.mark.parametrize("task", ["train_lgan", "train_pc2cad", "equal_budget"])
def test_one_process_tasks_under_ddp_sim(task, tmp_path):
    """The other tasks that train on one process refuse a distributed trainer before they
    read anything, and name the command without it (the config as the CLI composes it)."""
    import importlib

    from deepcad_lit.cad import UsageError
    from test_train_cli import compose_run

    extra, fix_start = ONE_PROCESS[task]
    cfg = compose_run([f"task={task}", "trainer=ddp_sim", *extra], tmp_path)
    with pytest.raises(UsageError) as caught:
        importlib.import_module(f"deepcad_lit.tasks.{task}").run(cfg)
    assert caught.value.message.startswith(f"task={task} runs on one process (")
    assert caught.value.message.endswith("this run asks for trainer.strategy=ddp_spawn")
    # outside a Hydra run there is no command line to repeat: the task's own name and options
    assert caught.value.fix.startswith(fix_start.split(" python")[0])
    assert "trainer=ddp_sim" not in caught.value.fix.split(";")[0]
    assert not (tmp_path / "checkpoints").exists()
