"""``python -m deepcad_lit`` (``task=main``): the whole path in one bounded run, ending in a
report with pictures.

    python -m deepcad_lit                           # built-in procedural data, ~10 minutes
    python -m deepcad_lit budget=30                 # the same with 30 minutes
    python -m deepcad_lit data=deepcad data.root=DIR
    python -m deepcad_lit +experiment=ours          # the paper's schedule (no budget)

Stages, each in the run folder:

1. the autoencoder: ``task=train`` within ``budget x shares.autoencoder`` minutes (the
   learning-rate warm-up and decay sized to that time, :class:`~deepcad_lit.lit.callbacks.
   TimeBudget`), its best checkpoint tested on the test split (ACC_cmd, ACC_param); its
   recipe (batch, precision, schedule) is ``conf/experiment/main.yaml``, which
   ``task=equal_budget +experiment=main`` trains with too (:func:`autoencoder_stage_cfg`);
2. the test split reconstructed and scored by ``task=evaluate_ae``'s code (ACC, median CD,
   invalid ratio); ``n_reconstruct`` test models written as STEP with a gallery of each ground
   truth beside its reconstruction;
3. the latent GAN (``gan=true``): ``task=train_lgan`` within ``budget x shares.gan`` on the
   train split's latents (``gan_latents=train+pool``: those of the stream's pool too,
   :mod:`~deepcad_lit.tasks.train_lgan`), then ``n_generate`` generated models (STEP, STL,
   PNG) and their gallery, from N(0, 1) noise (the paper's) or, with ``truncation=TAU``,
   noise truncated to [-TAU, TAU] (named in the report and the gallery);
4. training curves (PNG), ``metrics.json`` and ``report.md`` (figures, configuration, machine,
   time, pictures inline), and a summary on the console saying where everything is.

``budget=null`` (what the experiments set) runs each stage on its own schedule (the paper's
1000 epochs, the GAN's 200,000 iterations).
"""

from __future__ import annotations

import copy
import functools
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from deepcad_lit.cad.atomic import write_text
from deepcad_lit.machine import choose_threads
from deepcad_lit.machine import describe as machine
from deepcad_lit.runs.registry import CONF_DIR
from deepcad_lit.runs.stages import autoencoder_stage_cfg, stage_cfg
from deepcad_lit.runs.tables import cd_cell, percent

log = logging.getLogger(__name__)

PAPER_AE = {"acc_cmd": 99.36, "acc_param": 97.47, "cd_median_x1e3": 0.787, "invalid_pct": 3.30}


def _minutes(cfg: DictConfig, stage: str) -> float | None:
    if cfg.get("budget") is None:
        return None
    return float(cfg.budget) * float(cfg.shares[stage])


# --- stages --------------------------------------------------------------------------------

def train_autoencoder(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    from deepcad_lit.runs.registry import task_entry
    minutes = _minutes(cfg, "autoencoder")
    log.info("stage 1: the autoencoder%s", f" ({minutes:.1f} min)" if minutes else "")
    return task_entry("train")(autoencoder_stage_cfg(cfg, run_dir, minutes))


def reconstruct_and_score(cfg: DictConfig, run_dir: Path, ckpt: str) -> dict[str, Any]:
    """Reconstruct the test split, score it, and picture ``n_reconstruct`` of them."""
    from hydra.utils import instantiate

    from deepcad_lit.cad.artifacts import export_model
    from deepcad_lit.cad import macro as M
    from deepcad_lit.cad.workers import CloudResult, sample_clouds
    from deepcad_lit.data.results import load_predictions, prediction_rows

    from deepcad_lit.runs.evaluation import default_gt_json, evaluate_predictions, write_report
    from deepcad_lit.runs.generation import write_generated
    from deepcad_lit.runs.reconstruction import load_model, reconstruct

    log.info("stage 2: reconstruct and score the test split")
    model = load_model(ckpt)
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    predictions = run_dir / "predictions"
    reconstruct(model, datamodule, predictions, progress=bool(cfg.get("progress", True)))
    preds, unreadable = load_predictions(predictions)
    report = evaluate_predictions(preds, gt_json=default_gt_json(cfg), n_points=2000,
                                  seed=int(cfg.seed or 0), workers=cfg.get("workers"),
                                  timeout=30.0, cache_dir=cfg.get("cache_dir"),
                                  progress=bool(cfg.get("progress", True)),
                                  unreadable=unreadable, protocols=("release", "strict"))
    eval_dir = run_dir / "evaluate_ae"
    write_report(eval_dir, cfg.get("method") or "Ours", report)

    # pictures and STEP files of the first n_reconstruct test models
    chosen = preds[: int(cfg.n_reconstruct)]
    folder = run_dir / "reconstructions"
    paths, no_solid = {}, {}
    for p in chosen:
        stem = p.id.replace("/", "_")
        paths[("gt", p.id)] = str(write_generated(folder / f"{stem}_gt.h5", p.id, p.gt_vec))
        rows = prediction_rows(p, "release")[1]      # the rows the release protocol builds
        if isinstance(rows, str):                    # none: the reason, and nothing to build
            no_solid[("rec", p.id)], rows = rows, M.eos_row()[None]
        paths[("rec", p.id)] = str(write_generated(folder / f"{stem}_rec.h5", p.id, rows))
    results = sample_clouds(paths, n_points=64, workers=cfg.get("workers"), timeout=30.0,
                            job=functools.partial(export_model, stl=False,
                                                  code=bool(cfg.get("code", True))),
                            progress=bool(cfg.get("progress", True)),
                            description="reconstructions -> STEP + PNG")
    results.update({key: CloudResult(None, reason) for key, reason in no_solid.items()})
    gallery = _pair_gallery(run_dir / "reconstruction_gallery.png", chosen, paths, results)
    s = report["summary"]
    return {"summary": s, "strict": report["protocols"]["strict"]["summary"],
            "eval_dir": str(eval_dir), "predictions": str(predictions),
            "reconstructions": str(folder), "gallery": str(gallery),
            "gallery_invalid": gallery_reasons(chosen, results),
            "step_files": sum(Path(v).with_suffix(".step").is_file() for v in paths.values()
                              if "_rec" in v),
            "scripts": [[p.id, _script(paths[("gt", p.id)]), _script(paths[("rec", p.id)])]
                        for p in chosen]}


def _script(vector_file: str) -> str | None:
    """The build123d script written beside a model's vector file, if there is one."""
    script = Path(vector_file).with_suffix(".py")
    return str(script) if script.is_file() else None


def _tile(path: str, result) -> tuple[np.ndarray | str, Any]:
    """(picture or failure reason, its framing) of one exported model."""
    from deepcad_lit.cad.artifacts import framed_picture
    return framed_picture(path, None if result.valid else result.reason or "invalid")


def gallery_reasons(chosen, results) -> dict[str, str]:
    """{id: why its reconstruction has no solid} of the gallery's models that have none (a
    ground truth without one said too), whole: the gallery's captions and report.md."""
    out = {}
    for p in chosen:
        rec, gt = results[("rec", p.id)], results[("gt", p.id)]
        why = [] if rec.valid else [rec.reason or "invalid"]
        why += [] if gt.valid else [f"ground truth: {gt.reason or 'invalid'}"]
        if why:
            out[p.id] = "; ".join(why)
    return out


def _pair_gallery(out: Path, chosen, paths, results) -> Path:
    """Each ground truth beside its reconstruction, each pair at one scale (the caption says
    where the two are too different in size for it)."""
    from deepcad_lit.cad.render import pair_gallery, save_png
    left = [_tile(paths[("gt", p.id)], results[("gt", p.id)]) for p in chosen]
    right = [_tile(paths[("rec", p.id)], results[("rec", p.id)]) for p in chosen]
    why = gallery_reasons(chosen, results)       # wrapped to the pair; whole in report.md
    captions = [f"{p.id}: {why.get(p.id, 'valid')}" for p in chosen]
    title = ("test models: ground truth beside reconstruction, each pair at one scale "
             "unless its caption says otherwise")
    return save_png(pair_gallery([t for t, _ in left], [t for t, _ in right], captions,
                                 title=title, left_frames=[f for _, f in left],
                                 right_frames=[f for _, f in right]), out)


#: the main job's keys of task=train_lgan's: the task file's merge would overwrite a key of
#: its own name, so the main job's are named apart (null: the task file's)
GAN_KEYS = {"gan_latents": "latents", "gan_latents_pool": "latents_pool",
            "gan_batch_size": "lgan_batch_size"}
#: the main job's keys of the GAN's model (``model=latent_gan``'s), where not null
GAN_MODEL_KEYS = {"gan_validity_weight": "validity_weight"}


def gan_stage_cfg(cfg: DictConfig, ae_ckpt: str) -> DictConfig:
    """``cfg`` as ``task=train_lgan`` composes it: the latent GAN's model config and the
    task's own settings (``conf/task/train_lgan.yaml``: trainer, callbacks, split, batch,
    latents), read from their one definition, with ``ae_ckpt`` set and the main job's
    :data:`GAN_KEYS` (``gan_latents=train+pool``, ``gan_batch_size=64``) over the task's and
    :data:`GAN_MODEL_KEYS` (``gan_validity_weight=W``) over the model's, where not null;
    ``gan_batch_size`` only within a budget (it was measured at the stage's 1.35 minutes;
    ``budget=null``, the paper's 200,000 iterations, keeps the paper's batch)."""
    task = OmegaConf.load(CONF_DIR / "task" / "train_lgan.yaml")
    for key in ("defaults", "task_name", "entry"):
        task.pop(key, None)
    gan_cfg = copy.deepcopy(cfg)
    OmegaConf.set_struct(gan_cfg, False)
    gan_cfg.model = OmegaConf.load(CONF_DIR / "model" / "latent_gan.yaml")
    ours = {task_key: cfg.get(key) for key, task_key in GAN_KEYS.items()
            if cfg.get(key) is not None}
    if cfg.get("budget") is None:                 # the paper's schedule: the paper's batch
        ours.pop(GAN_KEYS["gan_batch_size"], None)
    model = {model_key: cfg.get(key) for key, model_key in GAN_MODEL_KEYS.items()
             if cfg.get(key) is not None}
    return OmegaConf.merge(gan_cfg, task, {"ae_ckpt": ae_ckpt, **ours, "model": model})


def check_gan_latents(cfg: DictConfig) -> None:
    """The GAN stage's latents (``gan_latents``, ``gan_latents_pool``) refused before the
    autoencoder trains where they are no source or the data has no pool: a UsageError naming
    the main job's key."""
    from hydra.utils import instantiate

    from deepcad_lit.runs.latents import latent_sources

    task = OmegaConf.load(CONF_DIR / "task" / "train_lgan.yaml")
    latents = cfg.get("gan_latents") or task.latents
    if "pool" not in str(latents):
        latent_sources(latents, None, key="gan_latents", n_key="gan_latents_pool")
        return
    pool_n = cfg.get("gan_latents_pool")
    latent_sources(latents, task.latents_pool if pool_n is None else pool_n,
                   instantiate(cfg.data), key="gan_latents", n_key="gan_latents_pool")


def train_and_generate(cfg: DictConfig, run_dir: Path, ae_ckpt: str) -> dict[str, Any]:
    from deepcad_lit.runs.generation import check_truncation, generate, load_generator
    from deepcad_lit.runs.registry import task_entry

    minutes = _minutes(cfg, "gan")
    log.info("stage 3: the latent GAN%s", f" ({minutes:.1f} min)" if minutes else "")
    trained = task_entry("train_lgan")(stage_cfg(gan_stage_cfg(cfg, ae_ckpt), run_dir / "gan",
                                                 budget=minutes))
    gan, ae = load_generator(trained["checkpoint"])
    report = generate(gan, ae, run_dir / "generated", int(cfg.n_generate),
                      seed=int(cfg.seed or 0), workers=cfg.get("workers"), stl=True,
                      code=bool(cfg.get("code", True)),
                      truncation=check_truncation(cfg.get("truncation")),
                      gallery_n=int(cfg.n_generate), progress=bool(cfg.get("progress", True)))
    return {"train": trained, "generate": report}


def plot_curves(run_dir: Path) -> dict[str, str]:
    from deepcad_lit.runs.plots import plot_training_curves
    out = {}
    csvs = sorted((run_dir / "csv").rglob("metrics.csv"))      # the autoencoder's CSV log
    png = plot_training_curves(csvs[-1], run_dir / "training_curves.png") if csvs else None
    if png:
        out["autoencoder"] = str(png)
    if (run_dir / "gan" / "lgan_curves.png").is_file():          # task=train_lgan drew it
        out["gan"] = str(run_dir / "gan" / "lgan_curves.png")
    return out


# --- the report ----------------------------------------------------------------------------

def _rel(path: str | Path, run_dir: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(run_dir.resolve()))
    except ValueError:
        return str(path)


def write_markdown(run_dir: Path, cfg: DictConfig, result: dict[str, Any]) -> Path:
    ae, rec, gen = result["autoencoder"], result.get("reconstruction"), result.get("gan")
    m = result["machine"]
    lines = ["# deepcad-lit run report", "",
             f"{result['finished']} · {result['seconds'] / 60:.1f} minutes · data "
             f"`{result['data']}` · budget "
             f"{'none (the schedule' + chr(39) + 's own length)' if cfg.get('budget') is None else str(cfg.budget) + ' min'}",
             "", "## Autoencoder (test split)", "",
             "| | ACC_cmd % | ACC_param % | median CD x10^3 | invalid % "
             "| median CD x10^3, all models | close % |",
             "|---|---|---|---|---|---|---|"]
    for s in [rec["summary"], rec.get("strict")] if rec else []:     # the release protocol,
        if s:                                                         # the strict beside it
            lines.append(f"| this run ({ae.get('global_step')} steps, {s['models']} test "
                         f"models, {s.get('protocol_label', 'release protocol')}) | "
                         f"{percent(s['acc_cmd'])} | {percent(s['acc_param'])} | "
                         f"{cd_cell(s.get('cd_median_x1e3'))} | {percent(s['invalid_ratio'])} | "
                         f"{cd_cell(s.get('cd_median_all_x1e3'))} | "
                         f"{percent(s.get('close_share'))} |")
    lines.append(f"| the paper (full DeepCAD data, 1000 epochs) | {PAPER_AE['acc_cmd']} | "
                 f"{PAPER_AE['acc_param']} | {PAPER_AE['cd_median_x1e3']} | "
                 f"{PAPER_AE['invalid_pct']} | - | - |")
    if rec:
        lines += ["", "Median CD: the release's, over the models that build; over all models, "
                  "an invalid one counted as infinite (\"-\" when half or more are); close: "
                  "the share of all test models with CD <= "
                  f"{rec['summary'].get('close_cd_x1e3', 20):g} x 10^-3."]
    lines += ["", f"Best checkpoint: `{ae.get('best_checkpoint')}`; Lightning's test (release "
              f"protocol): ACC_cmd {percent(ae['metrics'].get('test/acc_cmd'))}, ACC_param "
              f"{percent(ae['metrics'].get('test/acc_param'))}.", ""]
    if rec:
        lines += ["### Ground truth beside reconstruction", "",
                  f"![reconstructions]({_rel(rec['gallery'], run_dir)})", "",
                  f"STEP files: `{_rel(rec['reconstructions'], run_dir)}/` "
                  f"({rec['step_files']} reconstructions built). Invalid by reason: "
                  f"{rec['summary']['invalid_by_reason'] or 'none'}.", ""]
        if rec.get("gallery_invalid"):
            lines += ["The gallery's models without a solid, and why:", "",
                      *[f"- `{mid}`: {why}" for mid, why in rec["gallery_invalid"].items()], ""]
        lines += _script_lines(rec.get("scripts"), run_dir)
    if gen:
        g = gen["generate"]
        strict = g.get("strict")              # the strict count beside the release protocol's
        beside = (f"; strict (the decoded rows as they are): {strict['valid']} valid "
                  f"({percent(strict['valid_share'])} %)" if strict else "")
        sources = gen["train"].get("latents_from") or {}
        on = (" on " + " + ".join(f"{n:,} {name}" for name, n in sources.items()) + " latents"
              if sources else "")
        weight = cfg.get("gan_validity_weight") or 0
        term = (f" (the generator's loss with the decoded-validity term, weight {weight:g}: "
                "not the paper's GAN)" if weight > 0 else "")
        lines += ["## Random generation (latent GAN)", "",
                  f"{gen['train']['iterations']} generator iterations{on}{term}; "
                  f"{g['drawn']} models drawn, {g['valid']} valid ({percent(g['valid_share'])} %, "
                  f"{g.get('protocol', 'strict')} protocol){beside}; failures: "
                  f"{g['failures_by_class'] or 'none'}.",
                  *([f"Sampling: {g['sampling']}."] if g.get("sampling") else []),
                  "",
                  f"![generated]({_rel(g['gallery'], run_dir)})" if g.get("gallery") else "",
                  "", *_generated_script_lines(g, run_dir)]
    for name, png in result.get("curves", {}).items():
        lines += [f"## Training curves ({name})", "", f"![{name}]({_rel(png, run_dir)})", ""]
    lines += ["## Time", "", "| stage | minutes |", "|---|---|"]
    lines += [f"| {k} | {v / 60:.2f} |" for k, v in result["stage_seconds"].items()]
    lines += ["", "## Machine", "", f"{m['cpu']}, {m['cores']} cores "
              f"(AMX {'yes' if m['amx'] else 'no'}, AVX512-BF16 "
              f"{'yes' if m['avx512_bf16'] else 'no'}), Python {m['python']}, torch "
              f"{m['torch']}, {m['threads']} threads, CUDA {'yes' if m['cuda'] else 'no'}.",
              *([f"Threads: {m['thread_choice']}."] if m.get("thread_choice") else []),
              "", "## Configuration", "", "```yaml",
              OmegaConf.to_yaml(cfg, resolve=True).strip(), "```", ""]
    path = run_dir / "report.md"
    write_text(path, "\n".join(lines))
    return path


def _link(path: str | None, run_dir: Path) -> str:
    return f"[{Path(path).name}]({_rel(path, run_dir)})" if path else "-"


SCRIPTS_NOTE = ("Each model as editable code: a build123d script (normalised units) that "
                "rebuilds its STEP file's solid; run it to write STEP and STL, or change its "
                "named parameters first.")


def _script_lines(scripts: list | None, run_dir: Path) -> list[str]:
    """The table of the reconstruction gallery's scripts (none written: no lines)."""
    if not scripts or not any(gt or rec for _, gt, rec in scripts):
        return []
    return ["#### Scripts of the gallery's models", "", SCRIPTS_NOTE, "",
            "| test model | ground truth | reconstruction |", "|---|---|---|",
            *[f"| {mid} | {_link(gt, run_dir)} | {_link(rec, run_dir)} |"
              for mid, gt, rec in scripts], ""]


def _generated_script_lines(g: dict, run_dir: Path) -> list[str]:
    """The scripts of the generated models (those with a solid)."""
    models = Path(g["out"]) / "models"
    scripts = sorted(models.glob("*.py")) if models.is_dir() else []
    if not scripts:
        return []
    return ["### Scripts of the generated models", "", SCRIPTS_NOTE, "",
            " · ".join(_link(str(p), run_dir) for p in scripts), ""]


def summary_lines(run_dir: Path, result: dict[str, Any]) -> list[str]:
    ae, rec, gen = result["autoencoder"], result.get("reconstruction"), result.get("gan")
    lines = [f"deepcad-lit main job finished in {result['seconds'] / 60:.1f} min "
             f"({result['machine']['cpu']}, {result['machine']['cores']} cores)"]
    if rec:
        s = rec["summary"]
        lines.append(f"  autoencoder, {s['models']} test models (release protocol): ACC_cmd "
                     f"{percent(s['acc_cmd'])}%, ACC_param {percent(s['acc_param'])}%, median CD "
                     f"x10^3 {cd_cell(s.get('cd_median_x1e3'))}, invalid "
                     f"{percent(s['invalid_ratio'])}% ({ae.get('global_step')} steps)")
        lines.append(f"    over all {s['models']} (an invalid one as infinite): median CD x10^3 "
                     f"{cd_cell(s.get('cd_median_all_x1e3'))}; close (CD <= "
                     f"{s.get('close_cd_x1e3', 20):g} x10^-3): {s.get('close', '-')} of "
                     f"{s['models']} ({percent(s.get('close_share'))}%)")
        if rec.get("strict"):
            t = rec["strict"]
            lines.append(f"    strict (the prediction up to its own EOS): ACC_cmd "
                         f"{percent(t['acc_cmd'])}%, ACC_param {percent(t['acc_param'])}%, invalid "
                         f"{percent(t['invalid_ratio'])}%")
    if gen:
        g = gen["generate"]
        strict = g.get("strict")
        beside = f"; strict: {strict['valid']}" if strict else ""
        lines.append(f"  latent GAN: {gen['train']['iterations']} iterations; {g['valid']} of "
                     f"{g['drawn']} generated models valid ({g.get('protocol', 'strict')} "
                     f"protocol{beside})"
                     + (f"; noise truncated to |n| <= {g['truncation']:g}"
                        if g.get("truncation") is not None else ""))
    files = [("report", run_dir / "report.md"), ("metrics", run_dir / "metrics.json"),
             ("checkpoint", ae.get("best_checkpoint"))]
    if rec:
        files += [("reconstruction gallery", rec["gallery"]),
                  ("reconstructed STEP", rec["reconstructions"]),
                  ("per-model scores", Path(rec["eval_dir"]) / "per_model.csv")]
    if gen:
        files += [("generated models", Path(gen["generate"]["out"]) / "models"),
                  ("generated gallery", gen["generate"].get("gallery")),
                  ("GAN checkpoint", gen["train"]["checkpoint"])]
    files += list(result.get("curves", {}).items())
    lines += [f"  {name}: {path}" for name, path in files if path]
    return lines


def refuse_distributed(cfg: DictConfig) -> None:
    """The distributed guard: a UsageError at once where the main job is asked for several
    processes, whose fix trains its autoencoder distributed by ``task=train`` (the same
    recipe and budget) and runs the rest of the job on one process from that checkpoint."""
    from deepcad_lit.runs.command import BEST_HINT, command, recipe_command, user_overrides
    from deepcad_lit.runs.processes import one_process_only

    rest = command(*user_overrides(drop=("trainer",)), "ckpt_path=RUN/checkpoints/BEST.ckpt",
                   "+train=false", torchrun=False)
    train = recipe_command(_minutes(cfg, "autoencoder"), bool(cfg.get("schedule_to_budget")))
    one_process_only(cfg, "main", "after the autoencoder it scores, draws and trains the latent "
                     "GAN in this process",
                     f"train the autoencoder distributed: {train}; then the rest of the job "
                     f"on one process from its checkpoint ({BEST_HINT}): {rest}")


def run(cfg: DictConfig) -> dict[str, Any]:
    from deepcad_lit.cad.workers import warm_up

    from deepcad_lit.runs.generation import check_truncation

    refuse_distributed(cfg)
    if cfg.get("gan", True):           # a bad truncation or latents refused before training
        check_truncation(cfg.get("truncation"))
        check_gan_latents(cfg)
    t0 = time.perf_counter()
    run_dir = Path(cfg.paths.output_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    # before the fork server starts: its imports would make a core look busy
    choose_threads(cfg.get("threads"))
    if cfg.get("workers") != 0:
        warm_up()
    stage_seconds: dict[str, float] = {}

    def timed(name: str, fn, *args):
        t = time.perf_counter()
        out = fn(*args)
        stage_seconds[name] = time.perf_counter() - t
        return out

    result: dict[str, Any] = {"machine": machine(), "data": str(cfg.data.root)}
    ae = timed("autoencoder", train_autoencoder, cfg, run_dir)
    result["autoencoder"] = ae
    ckpt = ae.get("best_checkpoint")
    if not ckpt or not Path(ckpt).is_file():
        last = run_dir / "checkpoints" / "last.ckpt"
        ckpt = str(last) if last.is_file() else None
    if ckpt and int(cfg.n_reconstruct) >= 0:
        result["reconstruction"] = timed("reconstruct + evaluate", reconstruct_and_score,
                                         cfg, run_dir, ckpt)
    if ckpt and cfg.get("gan", True):
        result["gan"] = timed("latent GAN + generate", train_and_generate, cfg, run_dir, ckpt)
    result["curves"] = timed("curves", plot_curves, run_dir)
    result["stage_seconds"] = stage_seconds
    result["seconds"] = time.perf_counter() - t0
    result["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    write_text(run_dir / "metrics.json", json.dumps(result, indent=2, default=str))
    write_markdown(run_dir, cfg, result)
    print("\n".join(summary_lines(run_dir, result)))
    return result
