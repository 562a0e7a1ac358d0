"""``task=train_lgan``: train the latent GAN on a frozen autoencoder's latents.

    python -m deepcad_lit task=train_lgan ae_ckpt=AE.ckpt [data=...] [budget=MINUTES]
    python -m deepcad_lit task=train_lgan ae_ckpt=AE.ckpt latents=train+pool [latents_pool=N]
    python -m deepcad_lit +experiment=lgan ae_ckpt=AE.ckpt

The latents of the data's ``split`` (train) come from ``task=encode``'s cache beside the
checkpoint, computed first if missing. The GAN's checkpoint records the autoencoder (path and
sha256). Writes, in the run dir: ``checkpoints/last.ckpt`` (+ periodic ones), ``lgan.ckpt``
(the final weights, what ``task=generate ckpt=...`` takes), ``metrics.json`` (iterations, the
last logged losses, where the latents came from: ``latents_from``) and ``lgan_curves.png``
when a CSV logger ran.

Which latents (``latents``; off by default):

- ``train`` (the default, the paper's): those of the ``split``, 1,800 models on the built-in
  data (1,266 on ``cad_json/0001``).
- ``train+pool``: those, then those of the first ``latents_pool`` (16,384) models of the
  procedural pool the data's training loop reads (:meth:`~deepcad_lit.data.datamodule.
  CADDataModule.training_pool`), every one once an epoch, shuffled together. ``pool``: the
  pool's alone. The pool's first models that may be trained on: the pool in order, less
  those whose vector is a validation or test vector, which the stream and the mix leave out
  by the same code (so exactly ``latents_pool`` latents; a pool with fewer is refused). Why:
  on ``data=procedural`` the autoencoder trains on the stream, 65,536 pool models in place
  of the fixed split's 1,800 (a seed space apart: those are models of the same generator
  that it never trained on); on the 1,800 alone the GAN learns the distribution from a
  sample a ninth the size of 16,384 pool models, which the decoder has trained on. Whether
  it helps (COV, MMD, JSD) is a lever row to measure (``benchmarks/gan_budget.py --row
  'pool 16k: latents=train+pool latents_pool=16384'``), not assumed here.
- The pool: ``data.stream``'s (``data=procedural``: ``<root>/stream/seed0-vectors/
  pool_65536.h5``), else ``data.mix``'s on real data (``data=shared0001
  data.mix.share=S``: by default the very same procedural file, the models the mix trained
  the autoencoder on beside the real ones). The mix's pool is used because it is what that
  autoencoder's decoder knows besides the real split; but its models are procedural, not
  real, so on real data the GAN then learns a mixture of real and procedural shapes while
  COV / MMD / JSD compare against the real test split: expect the lever to pull away from
  real data there, and measure it before using it. Data without a pool (the training split
  alone: ``data=shared0001`` without ``data.mix``, ``data.stream.enabled=false``, point
  clouds) is refused (a UsageError naming ``latents`` and the fix) before anything is read.
- The pool's latents are encoded once by ``task=encode``'s encoder (the data's batches,
  ``device``) into ``<ckpt stem>.latents.pool<N>.h5`` beside the checkpoint (atomic), with the
  checkpoint's hash and the pool's identity (:func:`~deepcad_lit.data.stream.pool_identity`),
  so another autoencoder or another pool never reads stale latents; later runs only read it.
  Before the fit, so outside the GAN's time budget (the budget's clock starts with the fit);
  in the main job's wall time, though. Its cost, an estimate, not measured: opening the
  65,536-model pool with its validation and test vectors left out (1.4 s measured,
  :mod:`~deepcad_lit.data.stream`), then 16,384 models through the encoder alone: for the
  main job's 128-wide 2 + 2-block network about a sixth of a training step (forward and
  backward of encoder and decoder) per batch of 64, its step ~0.12 s on 2 cores (2,472-2,702
  steps in 5.4 minutes), so ~256 batches x ~0.02 s, ~5-10 s with reading the items; for the
  release's 256/4/512 network (523-557 steps in 5.4 minutes) ~0.1 s a batch, ~30 s. Once per
  (autoencoder, N); the file holds 16,384 x 256 float32, 16 MiB.
- Novelty (``task=evaluate_gen``) is measured against the training split, as the paper's, and
  stays so: with pool latents the GAN learns, and may reproduce, pool models that are not in
  that split, and such a copy counts as novel. So there novelty says "not a copy of a
  training-split model", no longer "not a copy of a model the GAN learned from"; it is an
  upper bound of the paper's novelty (the share of generated vectors equal to a pool model
  is not measured).

Decoded validity (``model.validity_weight=W``; 0, the paper's, by default): the
generator also minimises W times ``-log P(valid)`` of its samples' decoding by the frozen
autoencoder (:mod:`deepcad_lit.models.validity`), which is loaded here for it.

The main job's GAN stage takes these as ``gan_latents`` / ``gan_latents_pool``
(``conf/task/main.yaml``; null: this task's own, ``train``).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import hydra
import lightning as L
from omegaconf import DictConfig, open_dict

from deepcad_lit.data.latents import LatentDataModule
from deepcad_lit.lit import precision
from deepcad_lit.machine import choose_threads
from deepcad_lit.runs.command import command, user_overrides
from deepcad_lit.runs.latents import ensure_latents, ensure_pool_latents, latent_sources
from deepcad_lit.runs.processes import one_process_only
from deepcad_lit.runs.records import scalar, write_json
from deepcad_lit.runs.training import instantiate_list, resume_checkpoint

log = logging.getLogger(__name__)

FINAL_NAME = "lgan.ckpt"


def run(cfg: DictConfig) -> dict[str, Any]:
    if not cfg.get("ae_ckpt"):
        raise ValueError("task=train_lgan needs ae_ckpt=PATH (an autoencoder checkpoint)")
    one_process_only(cfg, "train_lgan", "the latent GAN is a small MLP on cached latents",
                     "run it on one process, without the trainer overrides: "
                     + command(*user_overrides(drop=("trainer",)), torchrun=False)
                     + " (trainer=gpu on a GPU); only task=train trains distributed")
    choose_threads(cfg.get("threads"))
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    t0 = time.perf_counter()

    data = hydra.utils.instantiate(cfg.data)
    use_split, pool_n = latent_sources(cfg.get("latents"), cfg.get("latents_pool"), data)
    split, device = cfg.get("split", "train"), cfg.get("device") or "cpu"
    progress = bool(cfg.get("progress", True))
    path = pool_path = None
    if use_split:
        path, ref = ensure_latents(cfg.ae_ckpt, data, split, device, progress=progress,
                                   task="train_lgan")
    if pool_n:              # before the fit: outside the budget
        pool_path, ref = ensure_pool_latents(cfg.ae_ckpt, data, pool_n, device,
                                             progress=progress, task="train_lgan")
    latents = LatentDataModule(data, path, ref.sha256, split,
                               int(cfg.get("lgan_batch_size", 256)), int(cfg.seed or 0),
                               pool_path=pool_path, pool_n=pool_n)
    with open_dict(cfg):
        if cfg.model.generator.get("d_z") is None:
            cfg.model.generator.d_z = latents.d_z
    model = hydra.utils.instantiate(cfg.model, ae_ckpt=ref.path, ae_sha256=ref.sha256)
    if model.d_z != latents.d_z:
        raise ValueError(f"the GAN makes {model.d_z}-d latents; the autoencoder's are "
                         f"{latents.d_z}-d (model.generator.d_z)")
    if model.hparams.validity_weight > 0:     # the decoded-validity term reads its decoder
        from deepcad_lit.lit.frozen import load_frozen_autoencoder
        model.attach_autoencoder(load_frozen_autoencoder(ref.path, ref.sha256, device,
                                                         task="train_lgan"))
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    precision.apply(cfg.trainer, allow_bf16=False)
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks,
                                                 logger=loggers or False)
    log.info("latent GAN on %s latents of %s (autoencoder %s, sha256 %s...)",
             " + ".join(f"{n} {name}" for name, n in latents.counts.items()), data.root,
             ref.path, ref.sha256[:12])
    trainer.fit(model=model, datamodule=latents, ckpt_path=resume_checkpoint(cfg))
    final = output_dir / "checkpoints" / FINAL_NAME
    trainer.save_checkpoint(final, weights_only=False)   # whole: a resume can start from it

    metrics = {k: scalar(v) for k, v in trainer.callback_metrics.items()}
    result = {"method": cfg.get("method") or "l-GAN", "checkpoint": str(final),
              "ae_ckpt": ref.path, "ae_sha256": ref.sha256,
              "iterations": int(model.iterations_done), "critic_steps": int(model.critic_steps),
              "latents": str(path or pool_path), "n_latents": len(latents.latents.ids),
              "latents_from": dict(latents.counts),
              **({"pool_latents": str(pool_path)} if pool_path else {}),
              "seconds": time.perf_counter() - t0, "metrics": metrics}
    curves = _plot(trainer, output_dir)
    if curves:
        result["curves"] = str(curves)
    if trainer.is_global_zero:
        write_json(output_dir / "metrics.json", result)
    log.info("latent GAN: %d iterations (%d critic steps) in %.0fs -> %s",
             result["iterations"], result["critic_steps"], result["seconds"], final)
    return result


def _plot(trainer: L.Trainer, output_dir: Path) -> Path | None:
    """The losses and the Wasserstein estimate against the step, from the CSV logger."""
    from lightning.pytorch.loggers import CSVLogger

    csv = next((Path(lg.log_dir) / "metrics.csv" for lg in trainer.loggers
                if isinstance(lg, CSVLogger)), None)
    if csv is None or not csv.is_file():
        return None
    import csv as csv_module

    from deepcad_lit.runs.plots import plot_series

    with open(csv, newline="", encoding="utf-8") as f:
        rows = list(csv_module.DictReader(f))
    series = {}
    for name in ("train/loss_critic", "train/loss_generator", "train/wasserstein"):
        xy = [(float(r["step"]), float(r[name])) for r in rows if r.get(name) not in (None, "")]
        if xy:
            series[name.split("/")[1]] = ([x for x, _ in xy], [y for _, y in xy])
    if not series:
        return None
    return plot_series(series, output_dir / "lgan_curves.png", title="latent GAN",
                       xlabel="step", ylabel="value")
