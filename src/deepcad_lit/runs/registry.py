"""The tasks by name: ``conf/task/NAME.yaml`` names the function that runs each job
(``entry: deepcad_lit.tasks.NAME.run``), as ``python -m deepcad_lit task=NAME`` finds it.

A job that runs another job's whole run (the main job trains its autoencoder by
``task=train``; ``task=equal_budget`` scores by ``task=evaluate_ae``) calls it here by its
name rather than importing the other task: no task imports another, and a test that stands
in for a task's ``run`` stands in for it everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf


# the config folder Hydra reads (``__main__``: config_path="../../conf"), wherever the job runs
CONF_DIR = Path(__file__).resolve().parents[3] / "conf"


def task_settings(name: str) -> DictConfig:
    """The settings of ``conf/task/NAME.yaml``: the task's own keys, without its
    ``defaults``, ``task_name`` and ``entry``."""
    task = OmegaConf.load(CONF_DIR / "task" / f"{name}.yaml")
    for key in ("defaults", "task_name", "entry"):
        task.pop(key, None)
    return task


def task_entry(name: str) -> Callable[..., Any]:
    """The function that runs ``task=NAME`` (its ``entry``), looked up when called."""
    from hydra.utils import get_method

    return get_method(str(OmegaConf.load(CONF_DIR / "task" / f"{name}.yaml").entry))
