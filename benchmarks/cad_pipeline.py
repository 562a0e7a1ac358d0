"""Throughput of the CAD pipeline: JSON -> vector -> solid -> 2000 surface points, beside the
DeepCAD release's way of doing the same (``plain``), measured in the same run.

    .venv/bin/python benchmarks/cad_pipeline.py [--json-dir DIR] [--workers N] [--limit N]
                                                [--accuracy-models 24] [--no-all-cores]

Over the files of ``cad_json/0001`` (../shared/data):

- JSON -> release vector (files/s, every file, converted or not);
- release vector -> solid (shapes/s, the converted models): ``build_solid`` against ``plain``,
  the release's way written here with OpenCascade directly: per extrusion its edges, wires,
  face and one prism, one boolean per extrusion (fuse / cut / common, no face merging), and
  one BRepCheck of the final solid (the release itself checks nothing, ours always does; it
  makes a symmetric or two-sided extrusion of two prisms and one more fuse, here one prism
  spans both sides);
- solid -> 2000 points (clouds/s, the valid solids): ``sample_points`` against ``plain``, the
  release's way: a fresh BRepMesh at the release's tolerances (0.001 linear, 0.5 rad: the
  defaults of pythonocc's ``write_stl_file`` that its ``CADsolid2pc`` calls), the triangles
  as a trimesh mesh (through an in-memory binary STL, vertices merged as ``trimesh.load``
  does), ``trimesh.sample.sample_surface`` 2000 points. The release itself goes through an
  ASCII STL file on disk; that route is timed too (``release_file``) for comparison with
  figures taken of the release's own code.

Each comparison runs on one core (this process), model by model, the two ways interleaved
(alternating which goes first) on the same inputs, so that the load of a shared machine falls
on both; rates are per CPU second of this process. Then the stages on all cores
(``--workers`` processes, each timing its share; the rate is all items over the span from the
first start to the last end; ours only).

Then the accuracy of the sampler's mesh tolerance: the Chamfer distance (squared, over the
box diagonal^2) between a cloud of the default mesh and one of a much finer mesh (1/20 of the
chordal tolerance, 0.05 rad), minus the same between two clouds of the fine mesh (the
sampling noise): what the tolerances add.

The last line is one JSON object of the figures: ``vec2solid_ratio`` and ``points_ratio``
(ours over ``plain``, one core), the rates, ``cpu`` (the model name in /proc/cpuinfo).
"""

from __future__ import annotations

import argparse
import functools
import io
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from deepcad_lit.cad import CADFormatError, CADSequence, InvalidSolidError, load_json
from deepcad_lit.cad import macro as M
from deepcad_lit.cad.points import (ANGULAR_TOLERANCE, REL_MESH_TOLERANCE, mesh_tolerance,
                                    sample_points)
from deepcad_lit.cad.solid import build_solid, extent_range
from deepcad_lit.machine import cpu_name

print = functools.partial(print, flush=True)  # noqa: A001  (progress shows as it comes)
ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))
N_POINTS = 2000
# The release's mesh for its clouds (pythonocc's write_stl_file defaults): absolute linear
# deflection in normalised units, angular deflection in radians.
RELEASE_LINEAR_DEFLECTION = 0.001
RELEASE_ANGULAR_DEFLECTION = 0.5


# --- the release's way ("plain") ---------------------------------------------------------

def _gp(xyz):
    from OCP.gp import gp_Pnt
    return gp_Pnt(float(xyz[0]), float(xyz[1]), float(xyz[2]))


def _plain_wire(loop, plane, origin):
    """The loop's edges made one by one and chained by BRepBuilderAPI_MakeWire; a line of no
    length is left out (the release's only cleaning)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeWire
    from OCP.GC import GC_MakeArcOfCircle
    from OCP.gp import gp_Ax2, gp_Circ, gp_Dir

    from deepcad_lit.cad.curves import Circle, Line

    def world(p):
        return _gp(origin + p[0] * plane.x_axis + p[1] * plane.y_axis)

    wire = BRepBuilderAPI_MakeWire()
    for c in loop.curves:
        if isinstance(c, Circle):
            circ = gp_Circ(gp_Ax2(world(c.center), gp_Dir(*plane.normal)), float(abs(c.radius)))
            edge = BRepBuilderAPI_MakeEdge(circ).Edge()
        elif np.allclose(c.start, c.end):
            continue
        elif isinstance(c, Line):
            edge = BRepBuilderAPI_MakeEdge(world(c.start), world(c.end)).Edge()
        else:
            arc = GC_MakeArcOfCircle(world(c.start), world(c.mid), world(c.end)).Value()
            edge = BRepBuilderAPI_MakeEdge(arc).Edge()
        wire.Add(edge)
    return wire.Wire()


def plain_solid(vec):
    """The release's vector -> solid, plus one BRepCheck of the final solid: the TopoDS shape,
    or ValueError where the check fails (kernel errors propagate)."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepPrimAPI import BRepPrimAPI_MakePrism
    from OCP.gp import gp_Ax3, gp_Dir, gp_Pln, gp_Vec
    from OCP.TopoDS import TopoDS

    seq = CADSequence.from_vector(vec)
    body = None
    for ext in seq.extrudes:
        lo, hi = extent_range(ext)
        plane = ext.plane
        origin = plane.origin + lo * plane.normal
        loops, outer = ext.profile.loops, ext.profile.outer_index()
        pln = gp_Pln(gp_Ax3(_gp(origin), gp_Dir(*plane.normal), gp_Dir(*plane.x_axis)))
        face = BRepBuilderAPI_MakeFace(pln, _plain_wire(loops[outer], plane, origin))
        for k, loop in enumerate(loops):
            if k != outer:
                face.Add(TopoDS.Wire(_plain_wire(loop, plane, origin).Reversed()))
        prism = BRepPrimAPI_MakePrism(face.Face(), gp_Vec(*(plane.normal * (hi - lo)))).Shape()
        if body is None:
            body = prism
        elif ext.operation in (M.NEW_BODY, M.JOIN):
            body = BRepAlgoAPI_Fuse(body, prism).Shape()
        elif ext.operation == M.CUT:
            body = BRepAlgoAPI_Cut(body, prism).Shape()
        else:
            body = BRepAlgoAPI_Common(body, prism).Shape()
    if not BRepCheck_Analyzer(body).IsValid():
        raise ValueError("BRepCheck invalid")
    return body


def _plain_mesh(shape):
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.BRepTools import BRepTools

    BRepTools.Clean_s(shape)              # as fresh as the release's just-built solid
    BRepMesh_IncrementalMesh(shape, RELEASE_LINEAR_DEFLECTION, False,
                             RELEASE_ANGULAR_DEFLECTION, False)


def plain_points(solid, n: int = N_POINTS) -> np.ndarray:
    """The release's solid -> points, the mesh handed to trimesh in memory."""
    import trimesh
    from OCP.StlAPI import StlAPI_Writer

    shape = solid.wrapped
    _plain_mesh(shape)
    writer, buf = StlAPI_Writer(), io.BytesIO()
    writer.ASCIIMode = False
    writer.Write(shape, buf)
    buf.seek(0)
    return trimesh.sample.sample_surface(trimesh.load(buf, file_type="stl"), n)[0]


def release_file_points(solid, n: int = N_POINTS, folder: str | None = None) -> np.ndarray:
    """The release's own route: an ASCII STL file on disk, read back by trimesh."""
    import trimesh
    from OCP.StlAPI import StlAPI_Writer

    shape = solid.wrapped
    _plain_mesh(shape)
    path = os.path.join(folder or tempfile.gettempdir(), f"plain_{os.getpid()}.stl")
    writer = StlAPI_Writer()
    writer.ASCIIMode = True
    writer.Write(shape, path)
    try:
        return trimesh.sample.sample_surface(trimesh.load(path), n)[0]
    finally:
        os.remove(path)


# --- timing ---------------------------------------------------------------------------------

def interleaved(ways: dict, items: list) -> tuple[dict, dict]:
    """Each way over the same items on this core, alternating which way goes first; (CPU
    seconds, successes) per way. Any exception is a failure of that item."""
    seconds = {k: 0.0 for k in ways}
    ok = {k: 0 for k in ways}
    order = list(ways.items())
    for i, item in enumerate(items):
        for name, fn in (order if i % 2 == 0 else order[::-1]):
            t0 = time.process_time()
            try:
                fn(item)
                ok[name] += 1
            except Exception:
                pass
            seconds[name] += time.process_time() - t0
    return seconds, ok


def interleaved_rates(prefix: str, ways: dict, items: list) -> tuple[dict, dict]:
    """:func:`interleaved` over ``items``, as figures: per way its rate (``{prefix}_rate`` for
    ``ours``, ``{prefix}_{way}_rate`` for the others) and its time over ours'
    (``{prefix}_ratio`` for ``plain``, ``{prefix}_{way}_ratio`` for the others); and the
    successes per way."""
    secs, ok = interleaved(ways, items)
    figures = {}
    for name in ways:
        tag = prefix if name == "ours" else f"{prefix}_{name}"
        figures[f"{tag}_rate"] = len(items) / secs[name]
        if name != "ours":
            figures[f"{prefix}_ratio" if name == "plain" else f"{tag}_ratio"] = (
                secs[name] / secs["ours"])
    return figures, ok


def print_with_all_cores(line: str, figures: dict, args, paths, stage: str, key: str, unit: str,
                         who: str = "ours on all", tail: str = "") -> None:
    """``line``, then unless ``--no-all-cores`` the rate of ``stage`` on all cores (the figure
    ``{key}_rate_all``), then ``tail``."""
    if not args.no_all_cores:
        figures[f"{key}_rate_all"] = all_cores(stage, paths, args.workers)
        line += f"   {who} {args.workers} cores {figures[f'{key}_rate_all']:7.1f} {unit}/s"
    print(line + tail)


def each_or_none(fn, items, errors) -> list:
    """``fn`` of each item, None where it raises one of ``errors`` (the stages below)."""
    out = []
    for item in items:
        try:
            out.append(fn(item))
        except errors:
            out.append(None)
    return out


def to_vectors(paths):
    return each_or_none(lambda p: load_json(p).to_vector("release"), paths, CADFormatError)


def to_solids(vecs):
    return each_or_none(build_solid, vecs, (InvalidSolidError, CADFormatError))


def to_points(solids):
    return each_or_none(lambda s: sample_points(s, N_POINTS, seed=0), solids, InvalidSolidError)


def timed(stage, items):
    t0 = time.perf_counter()
    out = stage(items)
    return out, t0, time.perf_counter()


_BARRIER = None


def _init(barrier) -> None:
    global _BARRIER
    _BARRIER = barrier


def _worker(task):
    """One worker's share: prepare its inputs untimed, wait for the others, time the stage."""
    stage, paths = task
    if stage == "json":
        items, run = paths, to_vectors
    else:
        items = [v for v in to_vectors(paths) if v is not None]
        run = to_solids
        if stage == "points":
            items = [s for s in to_solids(items) if s is not None]
            run = to_points
    _BARRIER.wait()
    _, t0, t1 = timed(run, items)
    return len(items), t0, t1


def all_cores(stage, paths, workers) -> float:
    shares = [(stage, paths[k::workers]) for k in range(workers)]
    # Not "fork": this process has run the kernel, whose thread pools a fork would copy.
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["deepcad_lit.cad.solid", "deepcad_lit.cad.points"])
    with ctx.Pool(workers, initializer=_init, initargs=(ctx.Barrier(workers),)) as pool:
        parts = pool.map(_worker, shares)
    n = sum(p[0] for p in parts)
    return n / (max(p[2] for p in parts) - min(p[1] for p in parts))


# --- accuracy -------------------------------------------------------------------------------

def chamfer(a, b) -> float:
    from scipy.spatial import cKDTree
    return float((cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean())


def accuracy(solids, n_models: int) -> tuple[float, float, float]:
    """(mean excess, max excess, mean noise) of CD / diagonal^2 over ``n_models`` solids; the
    fine mesh: 1/20 of the chordal tolerance and 0.05 rad."""
    step = max(1, len(solids) // max(n_models, 1))
    excess, noise = [], []
    for s in solids[::step][:n_models]:
        diag2 = float(s.bounding_box(optimal=False).diagonal) ** 2
        fine_tol = mesh_tolerance(s) / 20
        fine = [sample_points(s, N_POINTS, seed=k, tolerance=fine_tol, angular_tolerance=0.05)
                for k in (10, 11, 12)]
        ours = [sample_points(s, N_POINTS, seed=k) for k in (20, 21)]
        base = np.mean([chamfer(fine[0], fine[1]), chamfer(fine[0], fine[2])]) / diag2
        test = np.mean([chamfer(fine[0], ours[0]), chamfer(fine[0], ours[1])]) / diag2
        excess.append(test - base)
        noise.append(base)
    return float(np.mean(excess)), float(np.max(excess)), float(np.mean(noise))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json-dir", type=Path, default=SHARED / "deepcad" / "cad_json" / "0001")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--limit", type=int, default=None, help="first N files only")
    ap.add_argument("--accuracy-models", type=int, default=24)
    ap.add_argument("--no-all-cores", action="store_true", help="skip the all-cores runs")
    args = ap.parse_args()
    if not args.json_dir.is_dir():
        sys.exit(f"no data at {args.json_dir}")
    paths = sorted(args.json_dir.glob("*.json"))[: args.limit]
    cpu = cpu_name()
    print(f"{len(paths)} files of {args.json_dir}; {cpu}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (rates are rough while the "
          "machine is shared; the ratios are measured interleaved)")
    figures: dict = {"cpu": cpu, "files": len(paths)}

    vecs, t0, t1 = timed(to_vectors, paths)
    converted = [v for v in vecs if v is not None]
    figures["json2vec_rate"] = len(paths) / (t1 - t0)
    print_with_all_cores(f"JSON -> vector : one core {figures['json2vec_rate']:7.1f} files/s",
                         figures, args, paths, "json", "json2vec", "files", who="all",
                         tail=f"   ({len(converted)} converted)")

    rates, ok = interleaved_rates("vec2solid", {"ours": build_solid, "plain": plain_solid},
                                  converted)
    figures.update(rates, vec2solid_valid=ok["ours"], vec2solid_plain_valid=ok["plain"],
                   vec2solid_models=len(converted))
    print_with_all_cores(
        f"vector -> solid: one core ours {figures['vec2solid_rate']:7.1f} shapes/s, plain "
        f"{figures['vec2solid_plain_rate']:7.1f}: x{figures['vec2solid_ratio']:.2f} "
        f"(valid {ok['ours']} / {ok['plain']} of {len(converted)})",
        figures, args, paths, "solid", "vec2solid", "shapes")

    solids = [s for s in to_solids(converted) if s is not None]
    with tempfile.TemporaryDirectory() as tmp:
        rates, _ = interleaved_rates(
            "points", {"ours": lambda s: sample_points(s, N_POINTS, seed=0), "plain": plain_points,
                       "release_file": lambda s: release_file_points(s, folder=tmp)}, solids)
    figures.update(rates, points_models=len(solids))
    print_with_all_cores(
        f"solid -> {N_POINTS} pts: one core ours {figures['points_rate']:7.1f} clouds/s, plain "
        f"{figures['points_plain_rate']:7.1f}: x{figures['points_ratio']:.2f}  (the release's "
        f"ASCII-file route {figures['points_release_file_rate']:.1f}: "
        f"x{figures['points_release_file_ratio']:.2f})",
        figures, args, paths, "points", "points", "clouds")

    if args.accuracy_models:
        mean_x, max_x, noise = accuracy(solids, args.accuracy_models)
        figures.update(cd_excess_mean=mean_x, cd_excess_max=max_x, cd_noise=noise)
        print(f"mesh tolerance {REL_MESH_TOLERANCE:g} x diagonal, {ANGULAR_TOLERANCE} rad: "
              f"CD excess over a much finer mesh (1/20 chordal, 0.05 rad) {mean_x:.1e} mean, "
              f"{max_x:.1e} max (x diagonal^2; sampling noise {noise:.1e}; the reported scale 1e-3)")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
