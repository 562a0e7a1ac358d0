"""Which test models make the median CD, and which of their parameters.

    .venv/bin/python benchmarks/worst_cd.py RUN [RUN ...] --out DIR

RUN: a folder holding ``evaluate_ae/per_model.csv`` and the prediction files it names (a seed's
folder of ``benchmarks/equal_budget.py --out``, or a ``task=evaluate_ae`` run's parent). For
every run: the Spearman correlation of per-model CD with ACC_param over the models that build,
the ten worst CDs, the invalid ones, and the share of each parameter that misses over the ten
worst against over all test models (a quantised continuous parameter misses where its level is
3 or more from the ground truth's, as ACC_param counts, format.md section 5; a flag f, b, u
where it differs; only rows whose command is the ground truth's, as ACC_param).

Writes ``DIR/cd_vs_acc_param.png`` (every run; an invalid model drawn as a cross at the top),
``DIR/worst10.png`` (the first run's ten worst, ground truth beside reconstruction, each drawn
on its own bounding box, so sizes are not comparable within a pair; the CD in the caption says
how far apart they are) and ``DIR/worst10.json``; the last line printed is that JSON.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import h5py
import numpy as np

#: the 16 parameters of a command row (format.md section 1), after the command column
NAMES = ("x", "y", "alpha", "f", "r", "theta", "phi", "gamma",
         "px", "py", "pz", "s", "e1", "e2", "b", "u")
FLAGS = {"f", "b", "u"}
ETA = 3  # ACC_param's tolerance: a miss is |level difference| >= 3


def read_run(run: Path) -> list[dict]:
    """Each test model of ``run``: id, CD x 10^3 (None where invalid), ACC_param, the vectors."""
    models = []
    for r in csv.DictReader(open(run / "evaluate_ae" / "per_model.csv")):
        with h5py.File(r["file"]) as f:
            gt, pred = f["gt_vec"][:], f["out_vec"][:]
        valid = r["valid"] == "True" and r["cd_x1e3"] != ""
        models.append({"id": r["id"], "cd": float(r["cd_x1e3"]) if valid else None,
                       "acc_param": float(r["acc_param"]) if r["acc_param"] else None,
                       "reason": r["reason"], "gt": gt, "pred": pred})
    return models


def miss_shares(models: list[dict]) -> dict[str, float | None]:
    """The share of each parameter that misses, over the rows whose command is right."""
    wrong, used = np.zeros(len(NAMES)), np.zeros(len(NAMES))
    for m in models:
        n = min(len(m["gt"]), len(m["pred"]))
        gt, pred = m["gt"][:n], m["pred"][:n]
        same = gt[:, 0] == pred[:, 0]
        for k, name in enumerate(NAMES):
            rows = same & (gt[:, 1 + k] >= 0)
            tol = 1 if name in FLAGS else ETA
            wrong[k] += (np.abs(gt[rows, 1 + k] - pred[rows, 1 + k]) >= tol).sum()
            used[k] += rows.sum()
    return {name: round(float(wrong[k] / used[k]), 3) if used[k] else None
            for k, name in enumerate(NAMES)}


def summarise(models: list[dict]) -> dict:
    from scipy.stats import spearmanr

    valid = [m for m in models if m["cd"] is not None]
    worst = sorted(valid, key=lambda m: -m["cd"])[:10]
    return {"n": len(models), "valid": len(valid),
            "spearman_cd_vs_acc_param": round(float(spearmanr(
                [m["acc_param"] for m in valid], [m["cd"] for m in valid]).statistic), 3),
            "worst10": [{"id": m["id"], "cd_x1e3": round(m["cd"], 2),
                         "acc_param": round(m["acc_param"], 3)} for m in worst],
            "invalid": [{"id": m["id"], "reason": m["reason"]} for m in models if m["cd"] is None],
            "miss_share_worst10": miss_shares(worst), "miss_share_all": miss_shares(models)}


def draw_worst(models: list[dict], worst_ids: list[str], title: str, path: Path) -> None:
    from deepcad_lit.cad.render import pair_gallery, render_item, save_png

    by_id = {m["id"]: m for m in models}
    left, right, captions = [], [], []
    for model_id in worst_ids:
        m = by_id[model_id]
        for vec, side in ((m["gt"], left), (m["pred"], right)):
            try:
                side.append(render_item(vec, size=256))
            except Exception as e:  # a picture's failure is its tile, not the script's
                side.append(f"no solid: {e}"[:120])
        captions.append(f"{model_id}: CD {m['cd']:.1f}e-3, ACC_param {100 * m['acc_param']:.0f}%")
    save_png(pair_gallery(left, right, captions, cols=2, title=title), path)


def plot(runs: dict[str, list[dict]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    top = max(m["cd"] for ms in runs.values() for m in ms if m["cd"] is not None) * 1.5
    for name, models in runs.items():
        valid = [m for m in models if m["cd"] is not None]
        ax.scatter([100 * m["acc_param"] for m in valid], [m["cd"] for m in valid], s=12,
                   label=f"{name} ({len(valid)} of {len(models)} build)")
        bad = [100 * m["acc_param"] for m in models if m["cd"] is None]
        ax.scatter(bad, [top] * len(bad), marker="x", color="k", s=20)
    ax.set_yscale("log")
    ax.set_xlabel("ACC_param %")
    ax.set_ylabel(f"CD x 10^3 (x: invalid, drawn at {top:.0f})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    runs = {f"{r.parent.name}/{r.name}": read_run(r) for r in args.runs}
    summary = {name: summarise(models) for name, models in runs.items()}
    for name, s in summary.items():
        print(f"{name}: {s['valid']} of {s['n']} build; Spearman(CD, ACC_param) "
              f"{s['spearman_cd_vs_acc_param']}")
        print("  worst ten:", ", ".join(f"{w['id']} {w['cd_x1e3']} ({100 * w['acc_param']:.0f}%)"
                                        for w in s["worst10"]))
        for key in ("miss_share_worst10", "miss_share_all"):
            print(f"  {key}:", {k: v for k, v in s[key].items() if v})
    plot(runs, args.out / "cd_vs_acc_param.png")
    first = next(iter(runs))
    draw_worst(runs[first], [w["id"] for w in summary[first]["worst10"]],
               f"the ten worst CDs of {first}: ground truth beside reconstruction",
               args.out / "worst10.png")
    (args.out / "worst10.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
