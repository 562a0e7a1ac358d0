"""One training process or several: how a run asks for several (:func:`distributed_request`),
and the check of the jobs that run on one (:func:`one_process_only`)."""

from __future__ import annotations

import os
from collections.abc import Mapping

import torch
from omegaconf import DictConfig

from deepcad_lit.cad.errors import UsageError


def distributed_request(trainer: Mapping, environ: Mapping[str, str] = os.environ) -> str | None:
    """How a run asks for more than one training process, in words (None: one process): a
    launcher's ``WORLD_SIZE`` (torchrun, Lightning's own DDP launcher), a distributed
    strategy (``trainer=ddp``, ``trainer=ddp_sim``), several devices or nodes."""
    world = int(environ.get("WORLD_SIZE") or 1)
    if world > 1:
        return f"{world} processes (WORLD_SIZE={world}, e.g. torchrun)"
    strategy = trainer.get("strategy", "auto")
    if isinstance(strategy, Mapping):         # conf/trainer/ddp*.yaml: DDP by its class
        target = str(strategy.get("_target_", ""))
        method = strategy.get("start_method")
        strategy = "ddp" + (f"_{method}" if method not in (None, "popen") else "") \
            if target.endswith("DDPStrategy") else target.rsplit(".", 1)[-1]
    strategy = str(strategy)
    if any(name in strategy.lower() for name in ("ddp", "fsdp", "deepspeed")):
        return f"trainer.strategy={strategy}"
    devices = trainer.get("devices", 1)
    if isinstance(devices, int) and devices > 1 or (
            not isinstance(devices, (int, str)) and len(devices) > 1):
        return f"trainer.devices={devices}"
    if str(devices) in ("-1", "auto") and str(trainer.get("accelerator")) in ("gpu", "cuda"):
        if torch.cuda.device_count() > 1:
            return f"trainer.devices={devices} ({torch.cuda.device_count()} GPUs)"
    if int(trainer.get("num_nodes", 1) or 1) > 1:
        return f"trainer.num_nodes={trainer.get('num_nodes')}"
    return None


def one_process_only(cfg: DictConfig, task: str, why: str, instead: str) -> None:
    """A UsageError, before anything runs, where a task that trains on one process is asked
    for several (:func:`distributed_request`): ``why`` it runs on one, and ``instead``, the
    fix (what to run in its place). Only ``task=train`` trains distributed."""
    found = distributed_request(cfg.get("trainer") or {})
    if found is not None:
        raise UsageError(f"task={task} runs on one process ({why}); this run asks for {found}",
                         instead)
