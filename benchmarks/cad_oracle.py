"""The CAD core's acceptance figures, against Onshape's own bounding boxes.

    .venv/bin/python benchmarks/cad_oracle.py [--json-dir DIR] [--workers N] [--step-models 20]
                                              [--limit N]

Every file of ``cad_json/0001`` (../shared/data) whose ``to_vector("release")`` succeeds is
built, in a worker pool that survives kernel crashes (``deepcad_lit.cad.workers.run_jobs``):

1. the oracle: the solid of the unquantised sequence (model units), its tight bounding box
   against ``properties.bounding_box`` (Onshape's box of the part): "match" = every face within
   1% of Onshape's diagonal, "sticks out" = some face beyond Onshape's by more than that,
   otherwise "inside". Each model that sticks out is named, with what its JSON shows;
2. the same for the solids of the ``faithful`` and ``release`` vectors (normalised units,
   against Onshape's box times ``seq.normalization_scale()``, 5% for quantisation);
3. validity of the faithful vectors (share that build a valid solid), failures by reason,
   with zero-volume extrusions skipped (the default) and without (``skip_degenerate=False``);
4. the extent semantics as evidence: the oracle of the models with symmetric or two-sided
   extrusions under the other readings (symmetric = ``extent_one`` in total; the release's
   two-sided = ``extent_two`` always against the normal);
5. STEP: ``export_step`` then build123d ``import_step`` of ``--step-models`` models, volumes
   to 1e-6 relative.

Prints a compact summary.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from deepcad_lit.cad import CADFormatError, CADSequence, load_json, macro as M
from deepcad_lit.cad.solid import FAILURE_REASONS, build_solid, export_step, failure_kind
from deepcad_lit.cad.workers import default_workers, run_jobs

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))

# The builds each model gets, in the order of the job's result rows.
BUILDS = ("json", "faithful", "release", "json_symmetric_total", "json_release_two_sided",
          "faithful_strict")
NOT_APPLICABLE, OK, FAILED = -1.0, 1.0, 0.0


def symmetric_total(seq: CADSequence) -> CADSequence | None:
    """The sequence read with symmetric = ``extent_one`` in total (half on each side)."""
    if not any(e.extent_type == M.SYMMETRIC for e in seq.extrudes):
        return None
    return replace(seq, extrudes=[replace(e, extent_one=e.extent_one / 2) if e.extent_type == M.SYMMETRIC
                                  else e for e in seq.extrudes])


def release_two_sided(seq: CADSequence) -> CADSequence | None:
    """The release's two-sided (format.md section 4): ``extent_one`` along the normal and
    ``extent_two`` against it, whatever the sign of ``extent_one``: with ``extent_one < 0``
    both go against the normal, spanning [min(e1, -e2), 0]."""
    if not any(e.extent_type == M.TWO_SIDED and e.extent_one < 0 for e in seq.extrudes):
        return None
    return replace(seq, extrudes=[
        replace(e, extent_type=M.ONE_SIDED, extent_one=min(e.extent_one, -e.extent_two), extent_two=0.0)
        if e.extent_type == M.TWO_SIDED and e.extent_one < 0 else e for e in seq.extrudes])


def _rows(make) -> np.ndarray:
    """(3, 3): [status, failure reason index, skipped extrusions], box min, box max."""
    out = np.full((3, 3), np.nan)
    try:
        model = make()
    except CADFormatError:
        out[0] = [FAILED, len(FAILURE_REASONS), 0]
        return out
    if model is None:
        out[0, 0] = NOT_APPLICABLE
        return out
    try:
        part = model() if callable(model) else build_solid(model)
    except Exception as e:          # one model's failure, classified; the run goes on
        kind = failure_kind(e)
        out[0] = [FAILED, FAILURE_REASONS.index(kind) if kind in FAILURE_REASONS else len(FAILURE_REASONS), 0]
        return out
    bb = part.bounding_box(optimal=True)          # tight, not the loose default box
    out[0] = [OK, -1, getattr(part, "skipped_extrusions", 0)]
    out[1] = [bb.min.X, bb.min.Y, bb.min.Z]
    out[2] = [bb.max.X, bb.max.Y, bb.max.Z]
    return out


def oracle_job(path: str, n_points: int = 0, seed: int = 0) -> np.ndarray:
    """(3 * len(BUILDS), 3) rows for one JSON file (see :func:`_rows`); picklable."""
    seq = load_json(path)
    faithful = seq.to_vector("faithful")
    makes = {
        "json": lambda: seq,
        "faithful": lambda: faithful,
        "release": lambda: seq.to_vector("release"),
        "json_symmetric_total": lambda: symmetric_total(seq),
        "json_release_two_sided": lambda: release_two_sided(seq),
        "faithful_strict": lambda: (lambda: build_solid(faithful, skip_degenerate=False)),
    }
    return np.concatenate([_rows(makes[b]) for b in BUILDS]).astype(np.float64)


def verdict(box: np.ndarray, ref: np.ndarray, tol: float) -> str:
    slack = tol * float(np.linalg.norm(ref[1] - ref[0]))
    if np.all(np.abs(box - ref) <= slack):
        return "match"
    return "out" if max(np.max(ref[0] - box[0]), np.max(box[1] - ref[1])) > slack else "inside"


def json_signs(path: Path) -> list[str]:
    """What a JSON file shows of features it does not describe."""
    data = json.loads(path.read_text())
    ents, signs = data["entities"], []
    used = {p["sketch"] for e in ents.values() if e.get("type") == "ExtrudeFeature" for p in e["profiles"]}
    order = [ents[i["entity"]] | {"id": i["entity"]} for i in data["sequence"]]
    last_ext = max((k for k, e in enumerate(order) if e["type"] == "ExtrudeFeature"), default=-1)
    if any(e["type"] == "Sketch" and e["id"] not in used for e in order[last_ext + 1:]):
        signs.append("unused sketch after the last extrusion (later features dropped)")
    if any(e["type"] == "ExtrudeFeature" and not e["profiles"] for e in order):
        signs.append("an extrusion without sketch profile")
    first = next((e for e in order if e["type"] == "ExtrudeFeature" and e["profiles"]), None)
    if first is not None and first["operation"] != "NewBodyFeatureOperation":
        signs.append(f"first extrusion is {first['operation']} (Onshape: adds to nothing)")
    return signs or ["none: Onshape's part is smaller than the sequence (material removed by "
                     "features the JSON does not record)"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json-dir", type=Path, default=SHARED / "deepcad" / "cad_json" / "0001")
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per model")
    ap.add_argument("--step-models", type=int, default=20)
    ap.add_argument("--limit", type=int, default=None, help="first N files only (a quick look)")
    args = ap.parse_args()
    if not args.json_dir.is_dir():
        sys.exit(f"no data at {args.json_dir}")

    t0 = time.perf_counter()
    files = sorted(args.json_dir.glob("*.json"))[: args.limit]
    models: list[tuple[Path, CADSequence]] = []
    for f in files:
        try:
            s = load_json(f)
            s.to_vector("release")
        except CADFormatError:
            continue
        models.append((f, s))
    print(f"converted: {len(models)} of {len(files)} files in {args.json_dir}")

    results: dict[int, object] = {}
    run_jobs([str(f) for f, _ in models], oracle_job, 0, 0, args.workers, args.timeout,
             lambda i, r: results.__setitem__(i, r))
    crashed = Counter(r.reason for r in results.values() if not r.valid)
    rows = {i: r.points.astype(np.float64).reshape(len(BUILDS), 3, 3)
            for i, r in results.items() if r.valid}

    def tally(build: str, tol: float, normalised: bool, only=None):
        c, names = Counter(), {"out": [], "inside": []}
        k = BUILDS.index(build)
        for i, (f, s) in enumerate(models):
            if only is not None and i not in only:
                continue
            if i not in rows:
                c["crashed"] += 1
                continue
            r = rows[i][k]
            if r[0, 0] == NOT_APPLICABLE:
                continue
            if r[0, 0] == FAILED:
                c["failed"] += 1
                continue
            ref = s.bbox * (s.normalization_scale() if normalised else 1.0)
            v = verdict(r[1:], ref, tol)
            c[v] += 1
            if v in names:
                names[v].append(i)
        return c, names

    def line(label, c):
        return (f"{label}: match {c['match']}  sticks out {c['out']}  inside {c['inside']}  "
                f"failed {c['failed']}" + (f"  crashed {c['crashed']}" if c["crashed"] else ""))

    c, names = tally("json", 0.01, False)
    print(line("oracle, unquantised JSON (1% of Onshape's diagonal)", c)
          + "   [targets: match >= 1240, sticks out <= 5; release: 1219 / 23]")
    for i in names["out"]:
        f, s = models[i]
        r = rows[i][0]
        diag = float(np.linalg.norm(s.bbox[1] - s.bbox[0]))
        by = max(np.max(s.bbox[0] - r[1]), np.max(r[2] - s.bbox[1])) / diag
        print(f"  sticks out: {f.stem} by {100 * by:.1f}% of the diagonal; JSON: {'; '.join(json_signs(f))}")
    for build in ("faithful", "release"):
        print(line(f"oracle, {build} vectors (5%, normalised units)", tally(build, 0.05, True)[0]))

    # Validity of the faithful vectors.
    n = len(models)
    for build, label in (("faithful", "skipping zero-volume extrusions"),
                         ("faithful_strict", "strict (a zero-volume extrusion fails)")):
        k = BUILDS.index(build)
        reasons, valid, skipped = Counter(), 0, 0
        for i in range(n):
            if i not in rows:
                reasons["worker crashed / timeout"] += 1
                continue
            r = rows[i][k]
            if r[0, 0] == OK:
                valid += 1
                skipped += r[0, 2] > 0
            else:
                idx = int(r[0, 1])
                reasons[FAILURE_REASONS[idx] if idx < len(FAILURE_REASONS) else "format error"] += 1
        extra = f", {skipped} of them with a skipped extrusion" if build == "faithful" else ""
        print(f"validity of faithful vectors, {label}: {valid}/{n} = {100 * valid / n:.2f}%{extra}"
              f"   failures: {dict(reasons.most_common())}   [target >= 99%; release 97.8%]")
    if crashed:
        print(f"  crashes / timeouts: {dict(crashed)}")

    # Extent semantics, on the models they concern.
    for build, label in (("json_symmetric_total", "symmetric read as extent_one in total"),
                         ("json_release_two_sided", "two-sided read the release's way")):
        k = BUILDS.index(build)
        concerned = {i for i in rows if rows[i][k][0, 0] != NOT_APPLICABLE}
        ours = tally("json", 0.01, False, concerned)[0]
        alt = tally(build, 0.01, False, concerned)[0]
        print(f"semantics, {len(concerned)} models concerned: ours {dict(ours)}  vs  {label} {dict(alt)}")

    # STEP round trip.
    from build123d import import_step
    worst, ok, done = 0.0, 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for f, s in models:
            if done >= args.step_models:
                break
            try:
                part = build_solid(s.to_vector("faithful"), name=f.name)
            except Exception:
                continue
            back = import_step(export_step(part, Path(tmp) / f"{f.stem}.step"))
            rel = abs(back.volume - part.volume) / part.volume
            worst, ok, done = max(worst, rel), ok + (rel <= 1e-6), done + 1
    print(f"STEP round trip: {ok}/{done} models keep their volume to 1e-6 (worst {worst:.1e})")
    print(f"({time.perf_counter() - t0:.0f} s, {args.workers} workers)")


if __name__ == "__main__":
    main()
