"""The latent GAN's training speed: its LightningModule under the Trainer of ``task=train_lgan``
against a plain torch loop of the same step, side by side in one run.

    .venv/bin/python benchmarks/latent_gan.py [--iterations 40] [--warmup 4] [--repeats 2]
        [--gans latent_gan latent_gan_release] [--latents 1800] [--threads auto|torch|N]
        [--profile] [OVERRIDES...]
    .venv/bin/python benchmarks/latent_gan.py --gans latent_gan lgan_batch_size=64 \\
        model.validity_weight=1          # the main job's batch, the decoded-validity term on

For each GAN (``model=latent_gan``: the paper's reading, 4 hidden layers, a linear output;
``model=latent_gan_release``: the release's, 3 hidden layers, LeakyReLU 0.01, a tanh output):

- ``module``: :class:`~deepcad_lit.lit.latent_gan.LatentGANModule` built from the model's
  config, trained by the Trainer that ``task=train_lgan`` builds (its trainer, callbacks and
  loggers, composed from ``conf/task/train_lgan.yaml``, precision resolved as the task does:
  fp32), stopping at its own ``iterations`` as the task's full schedule does;
- ``plain``: the same two networks (the same initial weights), the same WGAN-gp losses
  (``models.latent_gan.gradient_penalty``, weight ``gp_weight``), ``n_critic`` critic steps per
  generator step, the same Adam settings and the same batches (a DataLoader of batch
  ``lgan_batch_size``, shuffled, last partial batch dropped, as ``LatentDataModule``'s), written
  as a torch user writes it: no logging, no Trainer.

An iteration is one generator step (``n_critic`` critic steps and one generator step). Each
rate counts the ``--iterations`` after ``--warmup`` ones (so the Trainer's start-up, the first
kernels' warm-up and the first epoch's loader are not in it), from the end of one critic step
to the end of another; the two take turns ``--repeats`` times (the order swapped each round),
and the best round of each is its figure (the machine is shared: the best is the least
disturbed). The latents are ``--latents`` vectors of tanh(N(0, 1)) in 256 dimensions (the main
job's procedural training split has 1,800 models; the values do not change the arithmetic, the
count sets how often an epoch ends). Torch's threads: ``--threads`` as the training tasks take
``threads=`` (``auto``: :func:`deepcad_lit.machine.choose_threads`).

``--profile`` also prints torch's profiler table of 3 module iterations (where the time goes).

Prints each GAN's figures and the CPU; the last line is one JSON object: ``gans`` {name:
{``module_its``, ``plain_its``, ``ratio`` (module / plain), ``module_critic_steps_per_s``,
``plain_critic_steps_per_s``, ``module_rounds``, ``plain_rounds``}}, ``min_ratio``, ``cpu``,
``threads``, ``thread_choice``, ``iterations``, ``warmup``, ``repeats``, ``latents``,
``overrides``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from equal_budget import compose_config  # noqa: E402  (the CLI's config, composed here)

D_Z = 256


def gan_config(name: str, out: Path, overrides: tuple[str, ...] = ()):
    """``task=train_lgan model=NAME OVERRIDES`` as the CLI composes it, writing into ``out``;
    the generator's d_z set as the task sets it from the autoencoder's."""
    from omegaconf import open_dict

    cfg = compose_config(["task=train_lgan", f"model={name}", "ae_ckpt=none", *overrides])
    with open_dict(cfg):
        cfg.paths.output_dir = str(out)
        cfg.model.generator.d_z = D_Z
    return cfg


def latent_loader(z: torch.Tensor, batch: int, seed: int):
    """What ``LatentDataModule.train_dataloader`` gives for latents ``z``."""
    from torch.utils.data import DataLoader, TensorDataset
    return DataLoader(TensorDataset(z), batch_size=min(batch, len(z)), shuffle=True,
                      drop_last=True, generator=torch.Generator().manual_seed(seed))


def rate(marks: list[tuple[float, int]], warmup: int, iterations: int) -> tuple[float, float]:
    """(iterations/s, critic steps/s) between the first critic step that ended with ``warmup``
    iterations done and the first that ended with ``warmup + iterations`` done. ``marks``:
    (time, iterations done) after each critic step."""
    start = next(i for i, (_, it) in enumerate(marks) if it >= warmup)
    end = next(i for i, (_, it) in enumerate(marks) if it >= warmup + iterations)
    seconds = marks[end][0] - marks[start][0]
    return (marks[end][1] - marks[start][1]) / seconds, (end - start) / seconds


def decoder_net():
    """The frozen autoencoder network the validity term decodes through (module doc)."""
    import hydra

    cfg = compose_config(["task=train", "+experiment=main"])
    net = hydra.utils.instantiate(cfg.model).net
    net.eval()
    net.requires_grad_(False)
    return net


def plain_loop(gen, critic, hp, z: torch.Tensor, batch: int, seed: int, warmup: int,
               iterations: int, net=None) -> list[tuple[float, int]]:
    """The module's training step written as a plain torch loop (module doc), training
    ``gen`` and ``critic`` in place with the module's hyperparameters ``hp`` (``net``: the
    decoder of the validity term, where ``hp.validity_weight`` > 0); the marks."""
    from deepcad_lit.models.latent_gan import gradient_penalty
    from deepcad_lit.models.validity import syntax_nll

    gen.train()
    critic.train()
    betas = (hp.beta1, hp.beta2)
    opt_g = torch.optim.Adam(gen.parameters(), lr=hp.lr, betas=betas)
    opt_c = torch.optim.Adam(critic.parameters(), lr=hp.lr, betas=betas)
    loader = latent_loader(z, batch, seed)
    marks: list[tuple[float, int]] = []
    critic_steps = done = 0
    while done < warmup + iterations:
        for (real,) in loader:
            n = real.shape[0]
            with torch.no_grad():
                fake = gen(gen.sample_noise(n))
            score_real, score_fake = critic(real).mean(), critic(fake).mean()
            gp, _ = gradient_penalty(critic, real, fake)
            loss = score_fake - score_real + hp.gp_weight * gp
            opt_c.zero_grad(set_to_none=True)
            loss.backward()
            opt_c.step()
            critic_steps += 1
            if critic_steps % hp.n_critic == 0:
                critic.requires_grad_(False)
                fake = gen(gen.sample_noise(n))
                loss_g = -critic(fake).mean()
                if hp.validity_weight > 0:
                    nll = syntax_nll(net.command_logits(net.decode_hidden(fake)))
                    loss_g = loss_g + hp.validity_weight * nll.mean()
                opt_g.zero_grad(set_to_none=True)
                loss_g.backward()
                opt_g.step()
                critic.requires_grad_(True)
                done += 1
            marks.append((time.perf_counter(), done))
            if done >= warmup + iterations:
                break
    return marks


def module_fit(cfg, module, z: torch.Tensor, seed: int, warmup: int, iterations: int,
               profile: bool = False) -> list[tuple[float, int]]:
    """``module`` trained by ``task=train_lgan``'s Trainer for ``warmup + iterations``
    iterations (its own stopping rule); the marks, from a callback after each batch."""
    import hydra
    import lightning as L

    from deepcad_lit.lit import precision
    from deepcad_lit.tasks.train import instantiate_list

    marks: list[tuple[float, int]] = []

    class Marks(L.Callback):
        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            marks.append((time.perf_counter(), int(pl_module.iterations_done)))

    class Data(L.LightningDataModule):
        def train_dataloader(self):
            return latent_loader(z, int(cfg.lgan_batch_size), seed)

    module.hparams.iterations = warmup + iterations
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    precision.apply(cfg.trainer, allow_bf16=False)
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=[*callbacks, Marks()],
                                      logger=loggers or False)
    if profile:
        from torch.profiler import ProfilerActivity, profile as torch_profile
        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            trainer.fit(module, datamodule=Data())
        print(prof.key_averages().table(sort_by="cpu_time_total", row_limit=25))
    else:
        trainer.fit(module, datamodule=Data())
    return marks


def fresh_module(cfg, initial: dict, net=None):
    """The GAN module of ``cfg`` with weights ``initial``; ``net``: the decoder its
    validity term reads (:func:`decoder_net`), attached where given."""
    import hydra
    module = hydra.utils.instantiate(cfg.model, ae_ckpt="", ae_sha256="")
    module.load_state_dict(initial)
    if net is not None:
        module.attach_autoencoder(SimpleNamespace(net=net))
    return module


def measure(name: str, ns: argparse.Namespace, z: torch.Tensor, work: Path) -> dict:
    import hydra

    cfg = gan_config(name, work / name, ns.overrides)
    torch.manual_seed(ns.seed)
    initial = hydra.utils.instantiate(cfg.model, ae_ckpt="", ae_sha256="").state_dict()
    net = decoder_net() if cfg.model.get("validity_weight", 0) > 0 else None
    batch = int(cfg.lgan_batch_size)
    rounds: dict[str, list[tuple[float, float]]] = {"module": [], "plain": []}
    for r in range(ns.repeats):
        order = ("plain", "module") if r % 2 == 0 else ("module", "plain")
        for kind in order:
            torch.manual_seed(ns.seed + r)
            module = fresh_module(cfg, initial, net)
            if kind == "plain":
                marks = plain_loop(module.generator, module.critic, module.hparams, z, batch,
                                   ns.seed, ns.warmup, ns.iterations, net)
            else:
                run_cfg = gan_config(name, work / name / f"round_{r}", ns.overrides)
                marks = module_fit(run_cfg, module, z, ns.seed, ns.warmup, ns.iterations)
            rounds[kind].append(rate(marks, ns.warmup, ns.iterations))
            print(f"  {name} round {r} {kind:6s}: {rounds[kind][-1][0]:6.2f} it/s "
                  f"({rounds[kind][-1][1]:6.2f} critic steps/s)", flush=True)
    if ns.profile:
        print(f"\n{name}: torch profiler, module, 3 iterations after 1")
        module_fit(gan_config(name, work / name / "profile", ns.overrides),
                   fresh_module(cfg, initial, net), z, ns.seed, 1, 3, profile=True)
    best = {k: max(v) for k, v in rounds.items()}
    return {"module_its": round(best["module"][0], 3), "plain_its": round(best["plain"][0], 3),
            "ratio": round(best["module"][0] / best["plain"][0], 3),
            "module_critic_steps_per_s": round(best["module"][1], 2),
            "plain_critic_steps_per_s": round(best["plain"][1], 2),
            "module_rounds": [round(v[0], 3) for v in rounds["module"]],
            "plain_rounds": [round(v[0], 3) for v in rounds["plain"]],
            "n_critic": int(cfg.model.n_critic), "batch": batch,
            "validity_weight": float(cfg.model.get("validity_weight", 0))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=40, help="iterations timed per round")
    ap.add_argument("--warmup", type=int, default=4, help="iterations before the timing")
    ap.add_argument("--repeats", type=int, default=2, help="rounds of each, taking turns")
    ap.add_argument("--gans", nargs="+", default=["latent_gan", "latent_gan_release"])
    ap.add_argument("--latents", type=int, default=1800, help="latent vectors to train on")
    ap.add_argument("--threads", default="auto", help="auto, torch or N (as threads=)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", action="store_true", help="torch profiler of the module")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides of task=train_lgan")
    ns = ap.parse_args()
    # argparse gives ``--gans a KEY=VALUE`` all to --gans; a GAN's name has no "="
    ns.overrides = tuple([g for g in ns.gans if "=" in g] + ns.overrides)
    ns.gans = [g for g in ns.gans if "=" not in g]
    if not ns.gans:
        ap.error("--gans names no GAN (model=latent_gan, latent_gan_release)")
    if ns.iterations < 1 or ns.warmup < 1 or ns.repeats < 1:
        ap.error("--iterations, --warmup and --repeats need at least 1")

    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("deepcad_lit.machine").setLevel(logging.INFO)
    warnings.filterwarnings("ignore", message=r".*does not have many workers.*")
    from deepcad_lit.machine import choose_threads, cpu_name
    choice = choose_threads(None if ns.threads == "auto" else ns.threads)
    cpu = cpu_name()
    print(f"cpu: {cpu}; torch {torch.__version__}, {torch.get_num_threads()} thread(s) "
          f"({choice.line}); {ns.latents} latents, {ns.warmup} + {ns.iterations} iterations "
          f"a round, {ns.repeats} rounds each; overrides: {' '.join(ns.overrides) or 'none'}",
          flush=True)
    z = torch.tanh(torch.randn(ns.latents, D_Z, generator=torch.Generator().manual_seed(ns.seed)))
    results = {}
    with tempfile.TemporaryDirectory(prefix="latent_gan_bench_") as tmp:
        for name in ns.gans:
            results[name] = measure(name, ns, z, Path(tmp))
    print("\n| GAN | module it/s | plain it/s | module / plain | critic steps/s module, plain |")
    print("|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['module_its']:.2f} | {r['plain_its']:.2f} | {r['ratio']:.3f} | "
              f"{r['module_critic_steps_per_s']:.1f}, {r['plain_critic_steps_per_s']:.1f} |")
    print(json.dumps({"gans": results, "min_ratio": min(r["ratio"] for r in results.values()),
                      "cpu": cpu, "threads": torch.get_num_threads(),
                      "thread_choice": choice.line, "iterations": ns.iterations,
                      "warmup": ns.warmup, "repeats": ns.repeats, "latents": ns.latents,
                      "overrides": list(ns.overrides)}))


if __name__ == "__main__":
    main()
