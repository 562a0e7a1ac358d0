"""Training curves from a Lightning CSVLogger file, and named series, as headless PNGs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from deepcad_lit.runs import plots

# The layout Lightning's CSVLogger writes: one row per log call, empty where not logged.
HEADER = ("epoch,lr-Adam,step,train/acc_cmd,train/loss_epoch,train/loss_step,val/acc_cmd,"
          "val/acc_param,val/loss")


def _metrics_csv(path: Path, epochs: int = 6, steps: int = 10) -> Path:
    rows = [HEADER]
    for e in range(epochs):
        for s in range(steps):
            step = e * steps + s
            rows.append(f"{e},0.001,{step},,,{8 / (1 + 0.1 * step):.4f},,,")
        end = (e + 1) * steps - 1
        rows.append(f"{e},,{end},,,,{0.5 + 0.07 * e:.4f},{0.3 + 0.05 * e:.4f},"
                    f"{7 / (1 + e):.4f}")
        rows.append(f"{e},,{end},{0.45 + 0.08 * e:.4f},{7.5 / (1 + e):.4f},,,,")
    path.write_text("\n".join(rows) + "\n")
    return path


def _image(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB"))


def test_curves_of_a_metrics_file(tmp_path):
    out = plots.plot_training_curves(_metrics_csv(tmp_path / "metrics.csv"),
                                     tmp_path / "plots" / "curves.png", title="run")
    img = _image(out)
    w, h = (round(v * plots.DPI) for v in plots.FIGSIZE)
    assert img.shape == (h, w, 3)
    left, right = img[:, : w // 2], img[:, w // 2:]
    for panel in (left, right):            # both panels have coloured curves in them
        colourful = np.ptp(panel.astype(int), axis=2) > 80
        assert colourful.sum() > 200
    assert not list(out.parent.glob(".tmp-*"))


def test_missing_columns_are_tolerated(tmp_path):
    only_val = tmp_path / "val.csv"
    only_val.write_text("epoch,step,val/loss\n0,9,3.0\n1,19,2.0\n2,29,1.5\n")
    img = _image(plots.plot_training_curves(only_val, tmp_path / "val.png"))
    w = img.shape[1]
    assert (np.ptp(img[:, : w // 2].astype(int), axis=2) > 80).sum() > 50     # the loss
    no_step = tmp_path / "nostep.csv"
    no_step.write_text("train/acc_cmd\n0.2\n0.5\n0.7\n")
    assert plots.plot_training_curves(no_step, tmp_path / "nostep.png").exists()
    nothing = tmp_path / "nothing.csv"
    nothing.write_text("epoch,step,lr-Adam\n0,1,0.001\n")
    assert plots.plot_training_curves(nothing, tmp_path / "nothing.png") is None
    assert not (tmp_path / "nothing.png").exists()
    with pytest.raises(FileNotFoundError, match="absent.csv"):
        plots.plot_training_curves(tmp_path / "absent.csv", tmp_path / "x.png")


def test_series_and_no_pyplot(tmp_path):
    out = plots.plot_series({"loss_d": ([0, 1, 2, 3], [1.0, 0.8, float("nan"), 0.7]),
                             "loss_g": (np.arange(4), np.array([2.0, 1.5, 1.2, 1.1]))},
                            tmp_path / "gan.png", title="latent GAN", ylabel="loss")
    img = _image(out)
    w, h = (round(v * plots.DPI) for v in plots.SINGLE_FIGSIZE)
    assert img.shape == (h, w, 3)
    with pytest.raises(ValueError, match="loss_d"):
        plots.plot_series({"loss_d": ([0, 1], [1.0])}, tmp_path / "bad.png")
    # Headless by construction: plotting imports neither pyplot nor a display backend.
    code = ("import sys; from deepcad_lit.runs import plots; "
            f"plots.plot_series({{'a': ([0, 1], [1, 2])}}, {str(tmp_path / 'a.png')!r}); "
            "bad = [m for m in sys.modules if m == 'matplotlib.pyplot' or 'tkagg' in m.lower()]; "
            "print(bad); assert not bad")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=120,
                   env={**{k: v for k, v in os.environ.items() if k != "DISPLAY"},
                        "MPLBACKEND": "TkAgg"})
