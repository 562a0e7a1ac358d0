"""Which checkpoint a training keeps: the checkpoint callback's monitor, or the validation CD.

``select=acc_param`` (the default) keeps what the ModelCheckpoint keeps (its monitor,
``val/acc_param``, ``conf/callbacks/model_checkpoint.yaml``). ``select=cd`` makes it keep its
``select_top_k`` best checkpoints by that monitor and, after the fit (outside the time budget),
scores each on at most ``select_n`` validation models with ``task=evaluate_ae``'s code
(``split=validation``: decode, build the solid with the kernel, Chamfer distance by the
release's protocol), then keeps the one with the lowest median CD over all of them, an
invalid model counted as infinite (``cd_median_all_x1e3``, evaluate_ae's figure of
:func:`deepcad_lit.metrics.functional.chamfer_over_all`), ties broken by the release's
median CD over the valid models (:func:`rank_key`). A checkpoint that cannot be scored (it
does not load, the evaluation fails, or none of its models is valid) is logged with the
reason and ranks last; where none can be scored the monitor's best stays.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deepcad_lit.cad.errors import UsageError

log = logging.getLogger(__name__)

#: the values of ``select``: the checkpoint callback's monitor, or the validation CD
SELECT_BY = ("acc_param", "cd")
SELECT_DIR = "select"            # <run dir>/select/<checkpoint stem>/: each candidate's scoring


@dataclass(frozen=True)
class Selection:
    """``select``, ``select_top_k`` and ``select_n`` of a config (:func:`select_options`)."""

    by: str = "acc_param"
    top_k: int = 5
    n: int | None = 100


def _positive(cfg, key: str, default: int | None, none_ok: bool) -> int | None:
    value = cfg.get(key, default)
    if value is None and none_ok:
        return None
    try:
        number = int(value)
        if number != float(value) or number < 1:
            raise ValueError
    except (TypeError, ValueError):
        raise UsageError(f"{key}={value!r}: a whole number of at least 1"
                         + (" (or null: all)" if none_ok else ""),
                         f"{key}={default}" if default is not None else f"{key}=null"
                         ) from None
    return number


def select_options(cfg) -> Selection:
    """The checkpoint selection a config asks for; a UsageError naming the key for a value
    that is not one (``select`` not in :data:`SELECT_BY`, ``select_top_k`` or ``select_n``
    not a whole number >= 1; ``select_n=null``: every validation model)."""
    by = cfg.get("select")
    by = "acc_param" if by is None else str(by)
    if by not in SELECT_BY:
        raise UsageError(f"select={by!r} is not a way to select the checkpoint",
                         "select=acc_param (the checkpoint callback's monitor, the default) "
                         "or select=cd (the lowest validation CD of its select_top_k best)")
    return Selection(by=by, top_k=_positive(cfg, "select_top_k", 5, none_ok=False),
                     n=_positive(cfg, "select_n", 100, none_ok=True))


def monitored_checkpoint(callbacks):
    """The first ModelCheckpoint with a monitor among ``callbacks`` (the one whose kept
    checkpoints ``select=cd`` scores), or None."""
    from lightning.pytorch.callbacks import ModelCheckpoint
    return next((c for c in callbacks if isinstance(c, ModelCheckpoint) and c.monitor), None)


def keep_top_k(callbacks, top_k: int) -> None:
    """Make the monitored ModelCheckpoint keep its ``top_k`` best checkpoints (its
    ``save_last`` and the ``last_checkpoint`` callback are left as they are); a UsageError
    where there is none."""
    ckpt = monitored_checkpoint(callbacks)
    if ckpt is None:
        raise UsageError("select=cd ranks the checkpoints a ModelCheckpoint with a monitor "
                         "keeps; this run has none",
                         "callbacks=default (or any set with model_checkpoint), or "
                         "select=acc_param")
    ckpt.save_top_k = int(top_k)


def candidates(ckpt_callback) -> list[tuple[str, float | None]]:
    """The checkpoints the callback keeps, with their monitored value, best first (by its
    ``mode``); its best path alone where it kept no list."""
    kept = {str(p): _float(v) for p, v in (ckpt_callback.best_k_models or {}).items()
            if os.path.isfile(p)}
    if not kept and ckpt_callback.best_model_path:
        kept = {str(ckpt_callback.best_model_path): _float(ckpt_callback.best_model_score)}
    sign = -1.0 if ckpt_callback.mode == "max" else 1.0
    return sorted(kept.items(), key=lambda kv: (math.inf if kv[1] is None or
                                                 not math.isfinite(kv[1]) else sign * kv[1]))


def _float(value) -> float | None:
    if value is None:
        return None
    try:
        value = float(value.item() if hasattr(value, "item") else value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _finite(value) -> float:
    """``value`` as a float, infinite where it is None or not finite (not measured: last)."""
    if value is None:
        return math.inf
    value = float(value)
    return value if math.isfinite(value) else math.inf


def rank_key(candidate: dict[str, Any]) -> tuple:
    """How a scored candidate ranks (lower first): one that failed (``failed``) after every
    other; then ``cd_median_all_x1e3`` (the median CD over all scored models, an invalid one
    infinite; None -- half or more invalid -- as infinite), then the release's median CD over
    the valid models ``cd_median_x1e3`` (None as infinite), then the monitored value
    (``monitor_value``, higher first; None last), then the order given (``rank_in``, the
    monitor's)."""
    monitor = candidate.get("monitor_value")
    return (candidate.get("failed") is not None,
            _finite(candidate.get("cd_median_all_x1e3")),
            _finite(candidate.get("cd_median_x1e3")),
            -monitor if monitor is not None and math.isfinite(monitor) else math.inf,
            candidate.get("rank_in", 0))


def rank_candidates(scored: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``scored`` best first by :func:`rank_key` (each given its ``rank_in`` where it has
    none: its place in ``scored``)."""
    for k, c in enumerate(scored):
        c.setdefault("rank_in", k)
    return sorted(scored, key=rank_key)


def _reason(e: BaseException) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


def validation_cfg(cfg, out_dir: Path, ckpt: str, n: int | None):
    """``cfg`` as ``task=evaluate_ae`` composes it, scoring ``ckpt`` on the validation split
    (at most ``n`` models, the datamodule's seeded subset ``data.max_val``) into
    ``out_dir`` by the release's protocol alone, every result file written anew."""
    from omegaconf import open_dict

    from .stages import evaluate_cfg

    sub = evaluate_cfg(cfg, out_dir, ckpt)
    with open_dict(sub):
        sub.split = "validation"
        sub.overwrite = True          # a rerun's checkpoint of the same name is another one
        sub.protocols_beside = []     # the release's protocol ranks; the strict one would
                                      # build every solid twice
        sub.method = f"{sub.method} validation {Path(ckpt).stem}"
        if n is not None:
            given = sub.data.get("max_val")
            sub.data.max_val = n if given is None else min(int(given), n)
    return sub


def score_candidate(cfg, ckpt: str, monitor_value: float | None, out_dir: Path,
                    n: int | None, monitor: str = "val/acc_param") -> dict[str, Any]:
    """One candidate's validation figures: ``path``, ``epoch``, ``step``, its monitored value
    (``monitor``, ``monitor_value``), ``task=evaluate_ae``'s on at most ``n`` validation
    models (``models``, ``cd_median_all_x1e3``, ``cd_median_x1e3``, ``invalid_ratio``,
    ``acc_cmd``, ``acc_param``, ``seconds``) and ``failed``: None, or why it could not be
    scored (it does not load, the evaluation raised, no model valid). Never raises for a bad
    checkpoint."""
    import time

    import torch

    from .registry import task_entry

    out: dict[str, Any] = {"path": str(ckpt), "epoch": None, "step": None,
                           "monitor": monitor, "monitor_value": monitor_value,
                           "models": None, "cd_median_all_x1e3": None, "cd_median_x1e3": None,
                           "invalid_ratio": None, "acc_cmd": None, "acc_param": None,
                           "seconds": None, "failed": None}
    t0 = time.perf_counter()
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        out["epoch"], out["step"] = state.get("epoch"), state.get("global_step")
        del state
        summary = task_entry("evaluate_ae")(validation_cfg(cfg, out_dir, ckpt, n))
    except Exception as e:        # noqa: BLE001 -- a bad candidate ranks last, the run goes on
        out["failed"] = f"could not be scored ({_reason(e)})"
    else:
        out.update({key: summary.get(key) for key in (
            "models", "cd_median_all_x1e3", "cd_median_x1e3", "invalid_ratio", "acc_cmd",
            "acc_param")})
        if not summary.get("cd_models"):
            out["failed"] = f"none of its {summary.get('models')} validation models is valid"
    out["seconds"] = round(time.perf_counter() - t0, 2)
    if out["failed"]:
        log.warning("select=cd: %s %s; it ranks last", ckpt, out["failed"])
    return out


def select_checkpoint(cfg, ckpt_callback, fallback: str, options: Selection,
                      output_dir: Path) -> tuple[str, dict[str, Any]]:
    """Score the checkpoints ``ckpt_callback`` kept (:func:`candidates`) on the validation
    split (:func:`score_candidate`, each into ``output_dir/select/<stem>``) and return the
    best by :func:`rank_key` with the record written to ``metrics.json``: ``selected_by``
    (``cd``; ``acc_param`` where no candidate could be scored and ``fallback``, the
    monitor's best, stays), ``selection`` (the options, ``monitor``, ``select_seconds`` and
    ``candidates``, best first, each with its ``rank``)."""
    import time

    t0 = time.perf_counter()
    kept = candidates(ckpt_callback)
    monitor = str(ckpt_callback.monitor)
    scored = []
    for k, (path, value) in enumerate(kept):
        log.info("select=cd: scoring candidate %d of %d, %s (%s %s) on at most %s validation "
                 "models", k + 1, len(kept), path, monitor, value,
                 options.n if options.n is not None else "all")
        scored.append({**score_candidate(cfg, path, value, output_dir / SELECT_DIR /
                                         Path(path).stem, options.n, monitor), "rank_in": k})
    ranked = rank_candidates(scored)
    for r, c in enumerate(ranked):
        c["rank"] = r
    usable = [c for c in ranked if c["failed"] is None]
    chosen = usable[0]["path"] if usable else (fallback or (kept[0][0] if kept else ""))
    record = {"selected_by": "cd" if usable else "acc_param",
              "selection": {"select": options.by, "select_top_k": options.top_k,
                            "select_n": options.n, "monitor": monitor,
                            "select_seconds": round(time.perf_counter() - t0, 2),
                            "candidates": ranked}}
    for c in ranked:
        log.info("select=cd: rank %d %s (epoch %s, step %s): %s %s, median CD x 10^3 over "
                 "all %d models %s, over the valid %s, invalid %s%s", c["rank"], c["path"],
                 c["epoch"], c["step"], monitor, c["monitor_value"], c["models"] or 0,
                 c["cd_median_all_x1e3"], c["cd_median_x1e3"], c["invalid_ratio"],
                 f" -- {c['failed']}" if c["failed"] else "")
    if usable:
        log.info("select=cd: %s selected (the monitor's best: %s)", chosen, fallback or None)
    else:
        log.warning("select=cd: no candidate could be scored; the monitor's best %s stays "
                    "(selected_by acc_param)", chosen or None)
    return chosen, record
