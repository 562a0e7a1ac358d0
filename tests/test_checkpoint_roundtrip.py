"""Checkpoint round trips through the real CLI, one per data config: the tiny model trains
for real steps with checkpointing (not fast_dev_run, which writes none), its run tests the
best checkpoint, and a fresh process reloads every best checkpoint with torch's default
(``weights_only``) loading and runs ``task=reconstruct`` with it. A checkpoint that cannot
be read back (a DictConfig in its hyperparameters, say) fails here.

Data configs: ``procedural`` (generated on first use into a temporary folder),
``shared0001`` (the real JSON of ../shared, a subset by ``data.max_*``), ``deepcad`` (a
folder in the release's layout: ``cad_vec/XXXX/ID.h5`` and the split file). ``fusion360`` has
no training split (it is a test set: tests/test_evaluate_fusion360.py reconstructs it).
The three trainings run side by side, then one process reloads all three checkpoints."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_train_cli import cli, cli_env, procedural_root  # noqa: F401 (fixture)

CONFIGS = ("procedural", "shared0001", "deepcad")
TRAIN = ["task=train", "model=autoencoder_tiny", "data.batch_size=8", "data.num_workers=0",
         "data.max_train=16", "data.max_val=4", "data.max_test=4", "trainer.max_epochs=2",
         "logger=csv", "test=true"]
STEPS = 2 * 2                      # 16 models / 8 a batch, 2 epochs


def _data_args(config: str, request, tmp: Path) -> list[str] | None:
    """The overrides that point ``config`` at test data; None where its data is absent."""
    if config == "procedural":
        return ["data=procedural", f"data.root={tmp / 'procedural'}", "data.generate.n=40",
                "data.generate.workers=1"]
    if config == "deepcad":
        root = request.getfixturevalue("procedural_root")
        tree = tmp / "release_layout"
        shutil.copytree(root / "cad_vec", tree / "cad_vec")       # no vectors.h5: the tree
        shutil.copy(root / "train_val_test_split.json", tree)
        return ["data=deepcad", f"data.root={tree}"]
    try:
        json_dir = request.getfixturevalue("deepcad_json_dir")
        split = request.getfixturevalue("split_file")
    except pytest.skip.Exception:
        return None
    return ["data=shared0001", f"data.convert_from={json_dir}", f"data.split_file={split}"]


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory) -> dict[str, tuple[Path, subprocess.CompletedProcess]]:
    """{config: (run dir, finished process)}; the trainings run in parallel."""
    tmp = tmp_path_factory.mktemp("roundtrip")
    data_args = {c: _data_args(c, request, tmp) for c in CONFIGS}     # data first: then
    started = {}                                                     # all start together
    for config, data in data_args.items():
        if data is None:
            continue
        run_dir = tmp / "runs" / config
        args = [*TRAIN, *data, f"hydra.run.dir={run_dir}"]
        started[config] = (run_dir, subprocess.Popen(
            [sys.executable, "-m", "deepcad_lit", *args], env=cli_env(), text=True,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    done = {}
    deadline = time.monotonic() + 600
    for config, (run_dir, proc) in started.items():
        out, err = proc.communicate(timeout=max(1, deadline - time.monotonic()))
        done[config] = (run_dir, subprocess.CompletedProcess(proc.args, proc.returncode,
                                                             out, err))
    return done


@pytest.mark.parametrize("config", CONFIGS)
def test_trains_with_checkpoints_and_tests_the_best(config, runs):
    if config not in runs:
        pytest.skip(f"no data for {config}")
    run_dir, proc = runs[config]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["global_step"] == STEPS
    best = Path(metrics["best_checkpoint"])
    assert best.parent == run_dir / "checkpoints" and best.name.startswith("epoch_")
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()
    assert 0 <= metrics["metrics"]["test/acc_cmd"] <= 1          # the best one, tested
    assert f"Restoring states from the checkpoint path at {best}" in proc.stdout


def test_best_checkpoints_reload_in_a_fresh_process(runs, procedural_root, tmp_path):
    """This process did not train: it loads each best checkpoint as torch loads by default,
    then one CLI process (a multirun) reconstructs the test split with each of them."""
    import torch

    from deepcad_lit.lit import CADAutoencoder

    trained = {c: Path(json.loads((d / "metrics.json").read_text())["best_checkpoint"])
               for c, (d, p) in runs.items() if p.returncode == 0}
    assert "procedural" in trained and "deepcad" in trained, "the trainings failed"
    for config, best in trained.items():
        state = torch.load(best, map_location="cpu")      # torch's default: weights_only
        assert state["global_step"] > 0, config
        model = CADAutoencoder.load_from_checkpoint(best, map_location="cpu")
        assert model.hparams.net_config["d_model"] == 64, config
    sweep = tmp_path / "reconstruct"
    ckpts = ",".join(str(trained[c]) for c in trained)
    cli(["-m", "task=reconstruct", f"ckpt={ckpts}", "data=deepcad",
         f"data.root={procedural_root}", "data.num_workers=0", "progress=false",
         f"hydra.sweep.dir={sweep}"])
    n_test = len(json.loads((procedural_root / "train_val_test_split.json").read_text())["test"])
    for job in range(len(trained)):
        files = sorted((sweep / str(job) / "predictions").glob("*.h5"))
        assert len(files) == n_test > 0, job
