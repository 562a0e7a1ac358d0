"""Training curves as PNG, headless: the loss and accuracies of a Lightning ``metrics.csv``,
and any named series (the latent GAN's losses).

matplotlib through its object API only (``Figure`` + ``FigureCanvasAgg``): no ``pyplot``, no
global backend switch, so importing this changes nothing for the caller and needs no display.
Files are written atomically.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from deepcad_lit.cad.atomic import atomic_path

log = logging.getLogger(__name__)

FIGSIZE = (11.0, 4.2)     # inches; at DPI: 1100 x 420 pixels
DPI = 100
SINGLE_FIGSIZE = (7.0, 4.2)


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out_png: str | os.PathLike) -> Path:
    out = Path(out_png)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return out


def read_metrics_csv(metrics_csv: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a CSVLogger ``metrics.csv`` as float arrays (NaN where a row has no
    value: each row holds what one ``log`` call wrote). Raises FileNotFoundError."""
    path = Path(metrics_csv)
    if not path.is_file():
        raise FileNotFoundError(f"metrics file {path} does not exist")
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        names = list(reader.fieldnames or [])
        cols: dict[str, list[float]] = {n: [] for n in names}
        for row in reader:
            for n in names:
                cols[n].append(_float(row.get(n)))
    return {n: np.asarray(v, dtype=np.float64) for n, v in cols.items()}


def _float(text) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _is_loss(name: str) -> bool:
    stage, _, metric = name.partition("/")
    return stage in ("train", "val") and metric.startswith("loss")


def _is_acc(name: str) -> bool:
    stage, _, metric = name.partition("/")
    return stage in ("train", "val", "test") and metric.startswith("acc")


def _style(name: str) -> dict:
    """Step-level values thin and faint, validation marked per epoch, test as one star."""
    if name.endswith("_step"):
        return {"linewidth": 0.8, "alpha": 0.45}
    if name.startswith("val/"):
        return {"linewidth": 1.2, "linestyle": "--", "marker": "o", "markersize": 3}
    if name.startswith("test/"):
        return {"linestyle": "none", "marker": "*", "markersize": 9}
    return {"linewidth": 1.6}


def _metric(name: str) -> str:
    """``train/loss_step`` -> ``loss``: what a column measures, whatever its stage."""
    metric = name.partition("/")[2]
    for suffix in ("_step", "_epoch"):
        if metric.endswith(suffix):
            metric = metric[: -len(suffix)]
    return metric


def _plot_columns(ax, cols: dict[str, np.ndarray], names: Sequence[str], x: np.ndarray) -> int:
    """Draw ``names`` against ``x``; one colour per metric (train and val of ``loss_cmd``
    alike), the stage told by the line style. Returns how many were drawn."""
    metrics = sorted({_metric(n) for n in names})
    drawn = 0
    for name in names:
        y = cols[name]
        ok = np.isfinite(y) & np.isfinite(x)
        if not ok.any():
            continue
        color = f"C{metrics.index(_metric(name)) % 10}"
        ax.plot(x[ok], y[ok], label=name, color=color, **_style(name))
        drawn += 1
    return drawn


def plot_training_curves(metrics_csv: str | os.PathLike, out_png: str | os.PathLike,
                         title: str | None = None) -> Path | None:
    """Two panels against the global step, from a Lightning CSVLogger ``metrics.csv``: the
    losses (``train/loss*``, ``val/loss*``; log scale when all positive) and the accuracies
    (``*/acc*``: ACC_cmd, ACC_param, in [0, 1]). Any column may be missing (a panel with
    nothing to draw says so); without ``step`` the rows are numbered. Returns ``out_png``, or
    None when the file has no loss or accuracy value at all (a run that logged nothing yet).
    Raises FileNotFoundError for a missing file."""
    cols = read_metrics_csv(metrics_csv)
    n_rows = len(next(iter(cols.values()))) if cols else 0
    loss = sorted(n for n in cols if _is_loss(n))
    acc = sorted(n for n in cols if _is_acc(n))
    if n_rows == 0 or not any(np.isfinite(cols[n]).any() for n in loss + acc):
        log.warning("%s has no loss or accuracy values to plot", metrics_csv)
        return None
    if "step" in cols and np.isfinite(cols["step"]).any():
        x, xlabel = cols["step"], "step"
    else:
        x, xlabel = np.arange(n_rows, dtype=np.float64), "row"

    fig = _new_figure(FIGSIZE)
    ax_loss, ax_acc = fig.subplots(1, 2)
    for ax, names, what in ((ax_loss, loss, "loss"), (ax_acc, acc, "accuracy")):
        drawn = _plot_columns(ax, cols, names, x)
        ax.set_xlabel(xlabel)
        ax.set_title(what)
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, f"no {what} logged", ha="center", va="center",
                    transform=ax.transAxes, color="gray")
    values = np.concatenate([cols[n][np.isfinite(cols[n])] for n in loss] or [np.zeros(0)])
    if values.size and values.min() > 0 and values.max() / values.min() > 20:
        ax_loss.set_yscale("log")
    ax_acc.set_ylim(0.0, 1.0)
    if title:
        fig.suptitle(title)
    return _save(fig, out_png)


def plot_series(series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                out_png: str | os.PathLike, title: str | None = None, xlabel: str = "step",
                ylabel: str = "") -> Path:
    """One panel of named curves ``{name: (x, y)}`` (e.g. the latent GAN's ``loss_g`` and
    ``loss_d`` against the step), NaNs skipped; returns ``out_png``."""
    fig = _new_figure(SINGLE_FIGSIZE)
    ax = fig.subplots()
    drawn = 0
    for name, (xs, ys) in series.items():
        x, y = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
        if x.shape != y.shape:
            raise ValueError(f"series {name!r}: x of shape {x.shape}, y of shape {y.shape}")
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.any():
            ax.plot(x[ok], y[ok], label=name, linewidth=1.4)
            drawn += 1
    if drawn:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "nothing logged", ha="center", va="center", transform=ax.transAxes,
                color="gray")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    return _save(fig, out_png)
