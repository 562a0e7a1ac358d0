"""The command a user types, for the fixes a job prints: ``python -m deepcad_lit ...``
(:func:`command`), this command's overrides (:func:`user_overrides`), the main job's recipe
as ``task=train`` (:func:`recipe_command`)."""

from __future__ import annotations

import os


def user_overrides(drop: tuple[str, ...] = ()) -> list[str]:
    """The overrides of this command (Hydra's record of it), less those whose key starts
    with one of ``drop``; [] outside a Hydra run."""
    try:
        from hydra.core.hydra_config import HydraConfig
        given = list(HydraConfig.get().overrides.task)
    except (ImportError, ValueError):
        return []
    return [o for o in given if not o.lstrip("+~").startswith(drop)]


def command(*overrides: str, torchrun: bool | None = None) -> str:
    """``python -m deepcad_lit OVERRIDES`` as a user types it (quoted where the shell needs
    it); ``torchrun`` (None: as this process was launched) its torchrun form."""
    import shlex
    if torchrun is None:
        torchrun = "TORCHELASTIC_RUN_ID" in os.environ
    if torchrun:
        launcher = f"torchrun --nproc_per_node {os.environ.get('LOCAL_WORLD_SIZE', 'N')} -m"
    else:
        launcher = "python -m"
    return " ".join([launcher, "deepcad_lit", *(shlex.quote(o) for o in overrides)])


def recipe_command(minutes: float | None, schedule_to_budget: bool) -> str:
    """``task=train`` with the main job's recipe (``+experiment=main``) and this command's
    overrides, within ``minutes`` (the schedule sized to them where ``schedule_to_budget``, as
    :func:`.stages.autoencoder_stage_cfg` does): the autoencoder of the main
    job or of ``task=equal_budget``, trained distributed."""
    budget = [] if minutes is None else [f"budget={minutes:g}"] + (
        ["model.scheduler=null"] if schedule_to_budget else [])
    return command("task=train", "+experiment=main", *budget,
                   *user_overrides(drop=("task=", "budget")))


BEST_HINT = "RUN: that run's folder, BEST: its metrics.json's best_checkpoint"
