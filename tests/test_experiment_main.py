"""conf/experiment/main.yaml, the main job's autoencoder recipe: the main job reads it, and
``task=equal_budget +experiment=main budget=5.4 data=procedural`` trains the autoencoder as
the main job's stage 1 does (what ``benchmarks/equal_budget.py --seeds K +experiment=main``
measures)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf, open_dict

from deepcad_lit.tasks import equal_budget, main, train

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
#: the main job's command line and the benchmark's run of its autoencoder stage
MAIN_JOB: list[str] = []
BENCHMARK = ["task=equal_budget", "+experiment=main", "budget=5.4", "data=procedural"]


def compose_run(overrides: list[str], output_dir: Path, conf: Path = CONF) -> DictConfig:
    """The config ``python -m deepcad_lit <overrides>`` runs, writing into ``output_dir``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=[f"paths.root_dir={ROOT}", *overrides],
                      return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        cfg.paths.output_dir = str(output_dir)
    return cfg


class _Trained(Exception):
    """Raised by the stand-in for task=train's run: the config it got is all we need."""


def training_cfg(monkeypatch, job, cfg: DictConfig, run_dir: Path) -> DictConfig:
    """The config that ``job`` (a function of the config and the run folder) hands to
    ``task=train``'s :func:`~deepcad_lit.tasks.train.run`."""
    seen = []

    def stand_in(stage_cfg):
        seen.append(stage_cfg)
        raise _Trained

    monkeypatch.setattr(train, "run", stand_in)
    with pytest.raises(_Trained):
        job(cfg, run_dir)
    (stage,) = seen
    return stage


def _resolved(cfg: DictConfig, key: str):
    return OmegaConf.to_container(OmegaConf.select(cfg, key), resolve=True)


def test_main_job_and_benchmark_train_the_same_autoencoder(monkeypatch, tmp_path):
    """The training configs of the main job's stage 1 (as tasks/main.py builds it) and of
    task=equal_budget +experiment=main budget=5.4 data=procedural, both writing into the same
    folder: the same model (network, optimizer, no scheduler of its own), data (batch 64,
    representation, no augmentation, the same files and split), trainer (fp32, clipping,
    validation after every epoch), callbacks (the budget-shaped warm-up over 5% of the
    budget, the checkpoint monitor), loggers, seed and budget."""
    run_dir = tmp_path / "run"
    main_cfg = training_cfg(monkeypatch, lambda c, d: main.train_autoencoder(c, d),
                            compose_run(MAIN_JOB, run_dir), run_dir)
    bench_cfg = training_cfg(monkeypatch, lambda c, d: equal_budget.run(c),
                             compose_run(BENCHMARK, run_dir), run_dir)

    # what the recipe says, in both
    for cfg in (main_cfg, bench_cfg):
        assert cfg.data.batch_size == 64
        assert cfg.data.representation == "ours" and cfg.data.augment is False
        assert cfg.trainer.precision == "32-true"
        assert cfg.trainer.gradient_clip_val == 1.0
        assert cfg.trainer.check_val_every_n_epoch == 1
        assert cfg.model.scheduler is None                # the budget shapes the lr
        assert cfg.callbacks.time_budget.warmup == 0.05
        assert cfg.callbacks.time_budget.final == 0.05
        assert cfg.callbacks.time_budget.shape_lr is True
        assert cfg.model.net._target_.startswith(                 # the release's network
            "deepcad_lit.models.release.ReleaseCADTransformer")
        assert cfg.model.net.d_model == 128 and cfg.model.net.dropout == 0.0
        assert cfg.test is True and cfg.get("ckpt_path") is None

    # and everything the autoencoder's training reads is the same
    assert _resolved(main_cfg, "model") == _resolved(bench_cfg, "model")
    assert _resolved(main_cfg, "data") == _resolved(bench_cfg, "data")
    assert _resolved(main_cfg, "trainer") == _resolved(bench_cfg, "trainer")
    assert _resolved(main_cfg, "logger") == _resolved(bench_cfg, "logger")
    main_callbacks, bench_callbacks = (_resolved(c, "callbacks") for c in (main_cfg, bench_cfg))
    # 9 minutes x 0.6 is 5.3999999999999995 in floating point, the benchmark's 5.4 is 5.4
    minutes = [c["time_budget"].pop("minutes") for c in (main_callbacks, bench_callbacks)]
    assert math.isclose(*minutes, rel_tol=1e-12) and math.isclose(minutes[0], 5.4)
    assert main_callbacks == bench_callbacks
    assert math.isclose(main_cfg.budget, bench_cfg.budget, rel_tol=1e-12)
    assert main_cfg.seed == bench_cfg.seed == 0


def test_the_main_job_reads_its_recipe_from_the_experiment(tmp_path):
    """A change in conf/experiment/main.yaml alone changes the main job (a copy of conf/ with
    the recipe's batch and warm-up edited); conf/task/main.yaml states none of the recipe."""
    task = OmegaConf.load(CONF / "task" / "main.yaml")
    assert "/experiment/main" in list(task.defaults)
    for key in ("data", "trainer", "callbacks", "model", "schedule_to_budget"):
        assert key not in task, key
    conf = tmp_path / "conf"
    shutil.copytree(CONF, conf)
    recipe = conf / "experiment" / "main.yaml"
    text = recipe.read_text()
    assert text.count("batch_size: 64") == 1 and text.count("warmup: 0.05") == 1
    recipe.write_text(text.replace("batch_size: 64", "batch_size: 48")
                      .replace("warmup: 0.05", "warmup: 0.2"))
    cfg = compose_run(MAIN_JOB, tmp_path / "run", conf)
    assert cfg.data.batch_size == 48 and cfg.callbacks.time_budget.warmup == 0.2
    assert compose_run(MAIN_JOB, tmp_path / "run").data.batch_size == 64     # the real one


def test_the_schedule_follows_a_budget_only(monkeypatch, tmp_path):
    """Without a budget (the paper's experiments: +experiment=ours sets budget=null) the main
    job keeps the model's own warm-up; task=equal_budget's default is the main job's recipe
    (+experiment=main need not be said); the recipe under task=train composes with its batch
    and precision."""
    run_dir = tmp_path / "run"
    paper = training_cfg(monkeypatch, lambda c, d: main.train_autoencoder(c, d),
                         compose_run(["+experiment=ours"], run_dir), run_dir)
    assert paper.budget is None and paper.model.scheduler.total_iters == 2000
    assert paper.data.batch_size == 64                     # the main job's, as before
    plain = training_cfg(monkeypatch, lambda c, d: equal_budget.run(c),
                         compose_run(["task=equal_budget", "budget=5.4"], run_dir), run_dir)
    recipe = training_cfg(monkeypatch, lambda c, d: equal_budget.run(c),
                          compose_run(BENCHMARK, run_dir), run_dir)
    assert _resolved(plain, "model") == _resolved(recipe, "model")
    assert plain.model.scheduler is None and plain.data.batch_size == 64
    trained = compose_run(["task=train", "+experiment=main"], run_dir)
    assert trained.data.batch_size == 64 and trained.trainer.precision == "32-true"
    assert trained.budget is None


# --- Table 2's methods: the recipe, and only their own keys ------------------------------

#: Table 2's experiments (conf/experiment/, the paper's order), their method, and the keys of
#: the recipe (main.yaml) each changes, resolved: nothing else may differ
TABLE2 = {
    "ours_aug": ("Ours+Aug", {"data.augment": True}),
    "ours": ("Ours", {}),
    "ablation_arcmid": ("Alt-ArcMid", {"data.representation": "arcmid"}),
    "ablation_trans": ("Alt-Trans", {"data.representation": "trans"}),
    "ablation_rel": ("Alt-Rel", {"data.representation": "rel"}),
    # no levels to regress: the ordinal targets and start are off (they refuse regr)
    "ablation_regr": ("Alt-Regr", {"data.representation": "regr", "model.ordinal_sigma": 0.0,
                                   "model.net.arg_embed_init": "normal"}),
    # Ours on the paper's network, the recipe's size (the row beside Ours)
    "ours_paper": ("Ours, paper's network", {
        "model.net._target_": "deepcad_lit.models.autoencoder.CADTransformer"
                              ".from_representation",
        "model.net.arg_embed_dim": 256}),
}
#: a run of the Table 2 sweep (docs/results.md), less its experiment (threads=1: no sampling here)
SWEEP = ["task=equal_budget", "budget=10", "data=shared0001", "seed=1", "threads=1"]


def _flat(tree, prefix: str = "") -> dict:
    if not isinstance(tree, dict):
        return {prefix[:-1]: tree}
    out = {}
    for key, value in tree.items():
        out.update(_flat(value, f"{prefix}{key}."))
    return out


def _trained_keys(cfg: DictConfig) -> dict:
    """Everything the autoencoder's training reads, resolved, as dotted keys."""
    tree = {k: _resolved(cfg, k) for k in ("model", "data", "trainer", "callbacks", "logger")}
    return {**_flat(tree), "seed": cfg.seed, "budget": cfg.budget}


@pytest.mark.parametrize("experiment", list(TABLE2))
def test_table2_methods_train_with_the_recipe(experiment, monkeypatch, tmp_path):
    """Each Table 2 experiment, as the Table 2 sweep runs it (task=equal_budget budget=10
    data=shared0001), trains what +experiment=main trains in the same run, but for its own
    keys (TABLE2): the release's network at 128 / 2 + 2 / 256 (d_z 256, no dropout), Adam
    2e-3, batch 64, clipping, validation every epoch, and the budget's schedule (no
    scheduler of the model's own; the warm-up and decay sized to the 10 minutes)."""
    from deepcad_lit.tasks.collect import PAPER_NETWORK_OURS
    run_dir = tmp_path / "run"
    stage = lambda c, d: equal_budget.run(c)                          # noqa: E731
    recipe = training_cfg(monkeypatch, stage, compose_run([*SWEEP, "+experiment=main"],
                                                          run_dir), run_dir)
    cfg = training_cfg(monkeypatch, stage, compose_run([*SWEEP, f"+experiment={experiment}"],
                                                       run_dir), run_dir)
    method, changes = TABLE2[experiment]
    assert cfg.method == method
    if experiment == "ours_paper":
        assert method == PAPER_NETWORK_OURS               # task=collect lists it after Ours
    # the recipe
    net = cfg.model.net
    assert (net.d_model, net.n_layers_enc, net.n_layers_dec, net.dim_ff, net.d_z) == \
        (128, 2, 2, 256, 256)
    assert net.dropout == net.attn_dropout == 0.0
    assert cfg.model.optimizer.lr == 2.0e-3 and cfg.data.batch_size == 64
    assert cfg.trainer.gradient_clip_val == 1.0 and cfg.trainer.check_val_every_n_epoch == 1
    # bounded by the budget, and the learning rate follows it
    assert cfg.budget == 10 and cfg.callbacks.time_budget.minutes == 10
    assert cfg.model.scheduler is None
    assert (cfg.callbacks.time_budget.warmup, cfg.callbacks.time_budget.final) == (0.05, 0.05)
    assert cfg.callbacks.time_budget.shape_lr is True
    # and nothing else differs from +experiment=main
    ours, theirs = _trained_keys(recipe), _trained_keys(cfg)
    differ = {k for k in ours.keys() | theirs.keys() if ours.get(k) != theirs.get(k)}
    derived = ({"model.representation", "model.net.representation"}   # ${data.representation}
               if "data.representation" in changes else set())
    assert differ == set(changes) | derived
    assert {k: theirs[k] for k in changes} == changes


def _readme_command(*needles: str) -> list[str]:
    """The overrides of the command line of README.md or docs/ holding every one of ``needles``
    (the Table 2 sweep: docs/results.md)."""
    import shlex
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for line in (ln for page in pages for ln in page.read_text(encoding="utf-8").splitlines()):
        if line.startswith("python -m deepcad_lit ") and all(n in line for n in needles):
            return shlex.split(line.split(" #")[0])[3:]
    raise AssertionError(f"no command of README.md or docs/ with {needles}")


def test_the_readme_table2_sweep(tmp_path):
    """The Table 2 command (docs/results.md): a multirun of the six methods (the paper's order) x
    seeds 0 and 1, seeds outermost (a sweep cut short has whole seeds), one run at a time
    (Hydra's basic launcher), 10 minutes each on cad_json/0001; Ours on the paper's network
    goes into a folder under it, so task=collect of that folder has both Ours rows."""
    args = _readme_command("-m", "task=equal_budget", "ablation_regr")
    assert args[0] == "-m"
    sweeps = [(o.split("=", 1)[0], o.split("=", 1)[1].split(",")) for o in args if "," in o]
    assert sweeps == [("seed", ["0", "1"]), ("+experiment", list(TABLE2)[:6])]
    fixed = [o for o in args[1:] if "," not in o]
    for override in ("budget=10", "data=shared0001", "hydra/launcher=basic"):
        assert override in fixed
    folder = next(o.split("=", 1)[1] for o in fixed if o.startswith("hydra.sweep.dir="))
    paper = _readme_command("-m", "task=equal_budget", "+experiment=ours_paper")
    assert [o for o in paper if "," in o] == ["seed=0,1"]
    assert f"hydra.sweep.dir={folder}/ours_paper" in paper
    assert _readme_command("task=collect", f"runs={folder}")
    assert {o for o in paper[1:] if "," not in o and not o.startswith("+experiment")
            and not o.startswith("hydra.sweep")} == {o for o in fixed
                                                    if not o.startswith("hydra.sweep")}
    for run in (["seed=0", "+experiment=ours_aug"], ["seed=1", "+experiment=ablation_regr"]):
        cfg = compose_run([o for o in args[1:] if "," not in o] + run, tmp_path / "run")
        assert cfg.hydra.launcher._target_.endswith("BasicLauncher")
        assert cfg.task_name == "equal_budget" and cfg.budget == 10
        assert cfg.data.convert_from.endswith("cad_json/0001")
