"""The checkpoints a task takes (:mod:`.checkpoint_kinds`: their kinds, :func:`expect`), and
the DeepCAD release's format both ways.

:func:`~.autoencoder.release_autoencoder_module` / :func:`~.latent_gan.release_gan_module`
build the LightningModules of a release file; :func:`import_release` writes ordinary
checkpoints of this project from them; :func:`export_release_autoencoder` /
:func:`export_release_gan` write a checkpoint of the ``release`` architecture in the release's
format (weights, the Adam moments where the checkpoint has them, the clock). The names of
:mod:`.checkpoint_kinds` are here too, as every task imports them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from ..cad.atomic import atomic_path
from .autoencoder import release_autoencoder_module
from .checkpoint_kinds import (AUTOENCODERS, GANS, KINDS, Checkpoint, CheckpointError,
                               MissingCheckpointError, expect, kind_of, read_checkpoint)
from .frozen import AutoencoderRef
from .latent_gan import release_gan_module

# the release's files do not record the head count: its code builds 8 (format.md section 8)
RELEASE_HEADS = 8
# what an imported checkpoint keeps of its release file (plain values: weights_only loads it)
RELEASE_META = "release"


# --- the release's files -> this project's checkpoints -------------------------------------

def _release_meta(ckpt: Checkpoint, keys: tuple[str, ...]) -> dict[str, Any]:
    return {"source": str(ckpt.path.resolve()), "kind": ckpt.kind,
            **{k: ckpt.state[k] for k in keys if k in ckpt.state}}


def _lightning_checkpoint(module, meta: dict[str, Any]) -> dict[str, Any]:
    """An ordinary checkpoint of ``module`` as Lightning writes one with
    ``save_weights_only``: its weights and hyperparameters, which ``load_from_checkpoint``
    and every task read; ``meta``: what it was imported from."""
    import lightning as L

    return {"epoch": int(meta.get("clock", {}).get("epoch", 0)),
            "global_step": int(meta.get("clock", {}).get("step", 0)),
            "pytorch-lightning_version": L.__version__,
            "state_dict": module.state_dict(),
            "hyper_parameters": dict(module.hparams),
            RELEASE_META: meta}


def import_release(ae: str | os.PathLike, out: str | os.PathLike,
                   lgan: str | os.PathLike | None = None) -> dict[str, str]:
    """Write ``out/autoencoder.ckpt`` (and ``out/lgan.ckpt``, recording the autoencoder by
    path and hash) from the release's files. Returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ae_file = expect(ae, ("release_autoencoder",), "ae", "import_release")
    module = release_autoencoder_module(ae_file)
    meta = _release_meta(ae_file, ("clock", "optimizer_state_dict", "scheduler_state_dict"))
    ae_out = out / "autoencoder.ckpt"
    with atomic_path(ae_out) as tmp:
        torch.save(_lightning_checkpoint(module, meta), tmp)
    written = {"autoencoder": str(ae_out)}
    if lgan is not None:
        gan_file = expect(lgan, ("release_gan",), "lgan", "import_release")
        ref = AutoencoderRef.of(ae_out)
        gan = release_gan_module(gan_file, ref.path, ref.sha256)
        meta = _release_meta(gan_file, ("clock", "optimizerG_state_dict",
                                        "optimizerD_state_dict"))
        gan_out = out / "lgan.ckpt"
        with atomic_path(gan_out) as tmp:
            torch.save(_lightning_checkpoint(gan, meta), tmp)
        written["latent_gan"] = str(gan_out)
    return written


# --- this project's checkpoints -> the release's files -------------------------------------

def _adam_state(optimizer_state: dict | None, order: list[int] | None, n_params: int,
                fallback: dict | None) -> dict:
    """A torch Adam ``state_dict`` over the release's parameter order: the checkpoint's own
    moments (``order[i]``: our index of the release's parameter i), the release file's
    optimizer state it was imported from, or a fresh one."""
    if optimizer_state and optimizer_state.get("param_groups"):
        group = {k: v for k, v in optimizer_state["param_groups"][0].items() if k != "params"}
        state = optimizer_state.get("state", {})
        moments = {i: state[j] for i, j in enumerate(order or range(n_params)) if j in state}
        return {"state": moments, "param_groups": [{**group, "params": list(range(n_params))}]}
    if fallback is not None:
        return fallback
    group = {"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0,
             "amsgrad": False, "maximize": False, "foreach": None, "capturable": False,
             "differentiable": False, "fused": None}
    return {"state": {}, "param_groups": [{**group, "params": list(range(n_params))}]}


def _clock(state: dict, meta: dict) -> dict[str, int]:
    if "clock" in meta:
        return dict(meta["clock"])
    return {"epoch": int(state.get("epoch", 0)), "minibatch": 0,
            "step": int(state.get("global_step", 0))}


def export_release_autoencoder(ckpt: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the release's ``ckpt_epoch*.pth`` of an autoencoder checkpoint of the
    ``release`` architecture (weights, Adam moments in the release's parameter order, clock).
    Another architecture: a CheckpointError naming the one it needs."""
    from ..models.networks import build_network
    from ..models.release import (RELEASE_KEYS, RELEASE_POSITION_BUFFERS, rename,
                                  state_dict_to_release)

    source = expect(ckpt, ("autoencoder",), "ckpt", "export_release")
    net_config = source.state["hyper_parameters"]["net_config"]
    arch = net_config.get("arch", "paper")
    if arch != "release":
        raise CheckpointError(
            f"ckpt={source.path} is an autoencoder of the {arch!r} architecture; the "
            "release's format holds only the 'release' architecture",
            "train with model=autoencoder_release (or import a release file with "
            "task=import_release) and export that checkpoint")
    if net_config.get("quantized") is False:
        raise CheckpointError(
            f"ckpt={source.path} is a regression network (Alt-Regr); the release's format "
            "holds a classification head of 257 levels a parameter",
            "export a checkpoint of a quantised representation")
    if net_config.get("n_heads") != RELEASE_HEADS:
        raise CheckpointError(
            f"ckpt={source.path} has {net_config.get('n_heads')} attention heads; the "
            f"release's format does not record the head count and its code uses "
            f"{RELEASE_HEADS}", f"train with model.net.n_heads={RELEASE_HEADS}")
    ours = {k[len("net."):]: v for k, v in source.state["state_dict"].items()
            if k.startswith("net.")}
    release = state_dict_to_release(ours)
    # the optimizer's parameter j is the module's j-th parameter: the network's, in order
    names = [n for n, _ in build_network(net_config).named_parameters()]
    index = {rename(n, RELEASE_KEYS): j for j, n in enumerate(names)}
    release_names = [k for k in release if k not in RELEASE_POSITION_BUFFERS]
    order = [index[k] for k in release_names]
    meta = source.state.get(RELEASE_META) or {}
    optimizer_states = source.state.get("optimizer_states") or [None]
    payload = {
        "clock": _clock(source.state, meta),
        "model_state_dict": release,
        "optimizer_state_dict": _adam_state(optimizer_states[0], order, len(release_names),
                                            meta.get("optimizer_state_dict")),
        "scheduler_state_dict": meta.get("scheduler_state_dict", {}),
    }
    return _save(payload, out)


def export_release_gan(ckpt: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the release's l-GAN ``ckpt_epoch*.pth`` of a latent GAN checkpoint of the
    release's architecture (three hidden layers, LeakyReLU 0.01, tanh)."""
    from ..models.latent_gan import state_dict_to_release

    source = expect(ckpt, ("latent_gan",), "ckpt", "export_release")
    hp = source.state["hyper_parameters"]
    g, d = hp["generator_config"], hp["critic_config"]
    release_like = (g.get("n_hidden") == 3 and g.get("tanh") and d.get("n_hidden") == 3
                    and g.get("slope") == 0.01 and d.get("slope") == 0.01)
    if not release_like:
        raise CheckpointError(
            f"ckpt={source.path} is a latent GAN of another architecture ({g.get('n_hidden')} "
            f"hidden layers, LeakyReLU {g.get('slope', 0.2)}, tanh {bool(g.get('tanh'))}); "
            "the release's format holds its own: 3 hidden layers, LeakyReLU 0.01, tanh",
            "train with model=latent_gan_release and export that checkpoint")
    weights = source.state["state_dict"]
    net_g = state_dict_to_release({k[len("generator."):]: v for k, v in weights.items()
                                   if k.startswith("generator.net.")})
    net_d = state_dict_to_release({k[len("critic."):]: v for k, v in weights.items()
                                   if k.startswith("critic.net.")})
    meta = source.state.get(RELEASE_META) or {}
    opt = source.state.get("optimizer_states") or [None, None]
    payload = {
        "clock": _clock(source.state, meta),
        "netG_state_dict": net_g,
        "netD_state_dict": net_d,
        "optimizerG_state_dict": _adam_state(opt[0], None, len(net_g),
                                             meta.get("optimizerG_state_dict")),
        "optimizerD_state_dict": _adam_state(opt[1], None, len(net_d),
                                             meta.get("optimizerD_state_dict")),
    }
    return _save(payload, out)


def _save(payload: dict, out: str | os.PathLike) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        torch.save(payload, tmp)
    return out


__all__ = ["KINDS", "AUTOENCODERS", "GANS", "Checkpoint", "CheckpointError",
           "MissingCheckpointError", "kind_of",
           "read_checkpoint", "expect", "release_autoencoder_module", "release_gan_module",
           "import_release", "export_release_autoencoder", "export_release_gan"]
