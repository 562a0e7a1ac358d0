"""Every checkpoint a task takes, recognised by what it holds, and the release's format.

Five kinds (:data:`KINDS`), told apart by their keys, never by the file's name:

- ``autoencoder``, ``latent_gan``, ``pc2cad``: Lightning checkpoints of this project
  (``task=train``, ``task=train_lgan``, ``task=train_pc2cad``), by their hyperparameters;
- ``release_autoencoder``, ``release_gan``: the DeepCAD release's ``ckpt_epoch*.pth`` files
  (format.md section 8), by their state dicts' names.

:func:`read_checkpoint` reads a file with ``weights_only=True`` and names its kind;
:func:`expect` is what a task calls for its option (``ckpt``, ``ae_ckpt``, ...): the file
where it is of a kind the option takes, else a :class:`CheckpointError` that says what the
file is and what the option needs ("this is a latent GAN checkpoint; ae_ckpt needs an
autoencoder checkpoint"). A missing file, a file torch cannot read, a file cut short and a
torch file of some other program each get their own message.

The release's format both ways: :func:`release_autoencoder_module` / :func:`release_gan_module`
build the LightningModules of a release file; :func:`import_release` writes ordinary
checkpoints of this project from them; :func:`export_release_autoencoder` /
:func:`export_release_gan` write a checkpoint of the ``release`` architecture in the release's
format (weights, the Adam moments where the checkpoint has them, the clock).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..cad import macro
from ..cad.atomic import atomic_path
from ..cad.errors import UsageError

KINDS = {
    "autoencoder": "an autoencoder checkpoint (task=train)",
    "latent_gan": "a latent GAN checkpoint (task=train_lgan)",
    "pc2cad": "a PointNet++ point-cloud encoder checkpoint (task=train_pc2cad)",
    "release_autoencoder": "the DeepCAD release's autoencoder (a ckpt_epoch*.pth of its "
                           "trainer: model_state_dict)",
    "release_gan": "the DeepCAD release's latent GAN (a ckpt_epoch*.pth of its l-GAN "
                   "trainer: netG_state_dict, netD_state_dict)",
}
AUTOENCODERS = ("autoencoder", "release_autoencoder")
GANS = ("latent_gan", "release_gan")

# the release's files do not record the head count: its code builds 8 (format.md section 8)
RELEASE_HEADS = 8
# the key whose presence marks the release's autoencoder state dict
_RELEASE_AE_KEY = "encoder.embedding.command_embed.weight"
# what an imported checkpoint keeps of its release file (plain values: weights_only loads it)
RELEASE_META = "release"


class CheckpointError(UsageError, ValueError):
    """A checkpoint that is missing, unreadable, or not of the kind an option takes."""


class MissingCheckpointError(CheckpointError, FileNotFoundError):
    """A checkpoint path with no file."""


@dataclass
class Checkpoint:
    """A checkpoint file as torch read it: its ``kind`` (a key of :data:`KINDS`) and
    contents (``state``)."""

    path: Path
    kind: str
    state: dict[str, Any]

    @property
    def description(self) -> str:
        return KINDS[self.kind]


def kind_of(state: Any) -> str | None:
    """The kind of a loaded checkpoint (a key of :data:`KINDS`), None for anything else."""
    if not isinstance(state, dict):
        return None
    if isinstance(state.get("model_state_dict"), dict) and \
            _RELEASE_AE_KEY in state["model_state_dict"]:
        return "release_autoencoder"
    if isinstance(state.get("netG_state_dict"), dict):
        return "release_gan"
    hp = state.get("hyper_parameters")
    if not isinstance(hp, dict) or "state_dict" not in state:
        return None
    if "generator_config" in hp:
        return "latent_gan"
    if "net_config" in hp and "ae_sha256" in hp:          # an encoder of a frozen autoencoder
        return "pc2cad"
    if "net_config" in hp:
        return "autoencoder"
    return None


def read_checkpoint(path: str | os.PathLike, option: str = "ckpt") -> Checkpoint:
    """The checkpoint at ``path`` (``weights_only=True``), of any kind of :data:`KINDS`.

    Raises :class:`CheckpointError` for a missing file, a file torch cannot read (naming
    whether it is cut short or not a torch file at all) and a torch file of another kind.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingCheckpointError(f"{option}={path}: no such file",
                                     f"{option}=PATH of an existing checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 -- truncated, not torch's, foreign pickle
        raise CheckpointError(f"{option}={path} is {_unreadable(path, e)}",
                              _fix(option)) from e
    kind = kind_of(state)
    if kind is None:
        keys = ", ".join(list(state)[:6]) if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{option}={path} is a torch file but not a checkpoint of this project nor of "
            f"the DeepCAD release (it holds: {keys})", _fix(option))
    return Checkpoint(path, kind, state)


def expect(path: str | os.PathLike, kinds: tuple[str, ...], option: str = "ckpt",
           task: str | None = None) -> Checkpoint:
    """:func:`read_checkpoint`, and a :class:`CheckpointError` unless its kind is one of
    ``kinds``: "<option>=PATH is <what it is>; <option> (of task=...) needs <kinds>"."""
    ckpt = read_checkpoint(path, option)
    if ckpt.kind not in kinds:
        of_task = f" of task={task}" if task else ""
        raise CheckpointError(
            f"{option}={ckpt.path} is {ckpt.description}; {option}{of_task} needs "
            f"{_needs(kinds)}", _fix(option, kinds))
    return ckpt


def _needs(kinds: tuple[str, ...]) -> str:
    if set(kinds) == set(AUTOENCODERS):
        return "an autoencoder checkpoint (task=train, or the release's ckpt_epoch1000.pth)"
    if set(kinds) == set(GANS):
        return ("a latent GAN checkpoint (task=train_lgan, or the release's "
                "ckpt_epoch200000.pth)")
    return " or ".join(KINDS[k] for k in kinds)


def _fix(option: str, kinds: tuple[str, ...] = AUTOENCODERS + GANS + ("pc2cad",)) -> str:
    where = {"autoencoder": "<run dir>/checkpoints/*.ckpt of task=train",
             "latent_gan": "<run dir>/checkpoints/lgan.ckpt of task=train_lgan",
             "pc2cad": "<run dir>/checkpoints/final.ckpt of task=train_pc2cad",
             "release_autoencoder": "the release's ckpt_epoch1000.pth",
             "release_gan": "the release's ckpt_epoch200000.pth"}
    return f"{option}=PATH of " + ", or ".join(where[k] for k in kinds)


def _unreadable(path: Path, error: Exception) -> str:
    """What a file torch cannot load is: empty, not a torch file at all, cut short, or a
    pickle of other objects than tensors and plain values."""
    with open(path, "rb") as f:
        head = f.read(8)
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(error))             # torch's bold markers
    first = next((line.strip() for line in text.splitlines() if line.strip()),
                 type(error).__name__).split(". ")[0]
    if not head:
        return "empty (0 bytes)"
    torch_file = head.startswith(b"PK") or head.startswith(b"\x80")   # zip, or a pickle
    if not torch_file:
        return f"not a checkpoint (not a file torch writes; it begins with {head[:8]!r})"
    if "Weights only load failed" in text:
        what = re.search(r"Unsupported global: GLOBAL (\S+)", text)
        return ("a pickle that holds objects other than tensors and plain values"
                f"{f' ({what.group(1)})' if what else ''}, which this project does not load "
                "(torch.load with weights_only=True)")
    if head.startswith(b"PK"):          # torch's zip container, its end missing
        return (f"a torch file cut short ({path.stat().st_size} bytes; killed while it was "
                f"written, or an incomplete copy?): {first}")
    return f"not a checkpoint torch can read ({first})"


# --- the release's files -> this project's modules -----------------------------------------

def release_autoencoder_module(ckpt: Checkpoint):
    """The CADAutoencoder of a release autoencoder file (the ``release`` architecture, its
    sizes read from the tensors), in eval mode, fp32."""
    from ..models.release import (ReleaseCADTransformer, release_config,
                                  state_dict_from_release)
    from .autoencoder import CADAutoencoder

    state = ckpt.state["model_state_dict"]
    sizes = release_config(state)
    n_args = sizes.pop("n_args")
    if n_args != macro.N_ARGS:
        raise CheckpointError(f"{ckpt.path}: a release autoencoder of {n_args} parameters a "
                              f"row; the release's vectors have {macro.N_ARGS}")
    net = ReleaseCADTransformer.from_representation("ours", **sizes)
    net.load_state_dict(state_dict_from_release(state))
    module = CADAutoencoder(net=net, representation="ours")
    return module.float().eval()


def release_gan_module(ckpt: Checkpoint, ae_ckpt: str = "", ae_sha256: str = ""):
    """The LatentGANModule of a release GAN file (three hidden layers, LeakyReLU 0.01, a
    tanh output: format.md section 8), in eval mode, fp32."""
    from ..models.latent_gan import (LatentCritic, LatentGenerator, mlp_config,
                                     state_dict_from_release)
    from .latent_gan import LatentGANModule

    g_state, d_state = ckpt.state["netG_state_dict"], ckpt.state["netD_state_dict"]
    g, d = mlp_config(g_state), mlp_config(d_state)
    generator = LatentGenerator(d_noise=g["d_in"], d_z=g["d_out"], d_hidden=g["d_hidden"],
                                n_hidden=g["n_hidden"], slope=0.01, tanh=True)
    critic = LatentCritic(d_z=d["d_in"], d_hidden=d["d_hidden"], n_hidden=d["n_hidden"],
                          slope=0.01)
    generator.load_state_dict(state_dict_from_release(g_state))
    critic.load_state_dict(state_dict_from_release(d_state))
    module = LatentGANModule(generator, critic, ae_ckpt=ae_ckpt, ae_sha256=ae_sha256)
    return module.float().eval()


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
    from .frozen import AutoencoderRef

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
