"""What a run writes: ``metrics.json`` (:data:`METRICS_NAME`, what ``task=collect`` reads),
JSON written atomically (:func:`write_json`), a logged value as JSON holds it
(:func:`scalar`)."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import torch

from deepcad_lit.cad.atomic import write_text


METRICS_NAME = "metrics.json"


def scalar(value: Any) -> float | int | str | None:
    """A logged value as JSON holds it: a tensor's number; None for nan or inf."""
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None                                   # JSON has no nan; "not measured"
    return value


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` to ``path`` atomically (temp file + os.replace)."""
    write_text(path, json.dumps(data, indent=2, sort_keys=True))
