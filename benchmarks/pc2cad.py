"""Speed of point cloud to CAD on CPU: the PointNet++ encoder, its sampling and grouping, and
``task=pc2cad`` end to end.

    .venv/bin/python benchmarks/pc2cad.py [--threads 1] [--ckpt PATH] [--files 6] [--quick]
                                          [--step-only] [--steps 8] [--profile] [--ae PATH]

Prints, with the CPU's name (/proc/cpuinfo) and the torch thread count:

- the training step of the recipe (``task=train_pc2cad +experiment=pc2cad_scanlike``: its
  encoder, Adam, MSE + the frozen decoder's cross-entropy, gradient clipping, batch 32, and
  its data: the first 64 models of ../shared/data's cad_json/0001 -- procedural models where
  it is absent -- sampled to 8,192-point clouds in a temporary cache, each batch drawn as its
  DataLoader draws them: subset, noise, jitter, the scan-like corruptions, the box frame),
  ms per step (data loading included), old against new, the two taking turns step by step
  from the same weights on the same batches: ``old`` is the code path of
  :func:`deepcad_lit.models.pointnet2.torch_loops` (the torch loops, the grouped rows
  through each whole MLP), ``new`` the default (the compiled loops, the first Linear before
  grouping). It checks on one batch that their FPS indices and ball query neighbours are
  equal at every level and prints the two losses and the largest z_hat difference.
  ``--profile``: each path's step by part (data, FPS, ball query, gather, the rest of the
  encoder's forward -- its MLPs --, the decoder's cross-entropy forward and backward, the
  encoder's backward, clipping and Adam). The autoencoder: ``--ae PATH``, else an untrained
  one of the autoencoder recipe's network (``+experiment=main``: the cost is the network's).
  ``--step-only``: this section alone;
- encoder forward (eval, no grad) ms per cloud of 2048 points at batch 1 and 128, for the
  supplement's configuration (conf/model/pc2cad.yaml) and the CPU one
  (conf/experiment/pc2cad_cpu.yaml); training step (forward + MSE + backward + Adam) ms per
  cloud at batch 32 for both;
- farthest point sampling (2048 -> 512) and ball query (512 centres, r 0.1, k 32) ms per
  cloud at batch 1 and 128;
- ``task=pc2cad`` seconds per file: in process (read, normalise, encode, decode, build the
  solid, STEP, PNG; the model loaded once, 1 worker), and the CLI's wall time per call (a
  fresh process: imports and the model's load included). ``--ckpt``: a checkpoint of
  task=train_pc2cad (default: the newest under logs/pc2cad0001/train/checkpoints); without
  one these are skipped. The files are meshes and scans of procedural models (generated into
  a temporary folder).

The last line is one JSON object of every figure. Figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from deepcad_lit.machine import cpu_bf16_units, cpu_name, keep_freed_memory
from deepcad_lit.models import PointNet2Encoder
from deepcad_lit.models import pointnet2 as P
from deepcad_lit.models.pointnet2 import ball_query, farthest_point_sample, gather_points

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))
#: the recipe whose training step is timed: its encoder, optimiser, loss terms, batch size,
#: point options and gradient clipping; its autoencoder: the main job's recipe
RECIPE = ("task=train_pc2cad", "+experiment=pc2cad_scanlike", "data=shared0001")
AE_RECIPE = ("task=train", "+experiment=main", "data=shared0001")
PAPER = dict(centres=(512, 256, 128), radii=(0.1, 0.2, 0.4), k=32,
             mlps=((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 512, 1024)),
             head=(512, 256))
CPU = dict(PAPER, k=16, mlps=((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 256, 512)),
           head=(256, 256))


def clouds(b: int, n: int = 2048, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * 1.5 - 0.75


def timed(fn, repeat: int = 1) -> float:
    """Best of ``repeat`` wall times of ``fn()`` in seconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def encoder_figures(name: str, config: dict, quick: bool) -> dict:
    torch.manual_seed(0)
    net = PointNet2Encoder(out_dim=256, **config).eval()
    out = {"parameters": sum(p.numel() for p in net.parameters())}
    with torch.no_grad():
        net(clouds(1))                                              # warm-up
        for b in ((1, 32) if quick else (1, 128)):
            x = clouds(b)
            out[f"forward_ms_per_cloud_b{b}"] = 1e3 * timed(lambda: net(x), 3 if b == 1 else 1) / b
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    x, target = clouds(32), torch.rand(32, 256) * 2 - 1

    def step():
        opt.zero_grad()
        torch.nn.functional.mse_loss(net(x), target).backward()
        opt.step()
    step()
    out["train_step_ms_per_cloud_b32"] = 1e3 * timed(step) / 32
    print(f"encoder {name:6s} {out['parameters']:>9,d} parameters: forward " +
          ", ".join(f"{v:.1f} ms/cloud at batch {k.rsplit('b', 1)[1]}" for k, v in out.items()
                    if k.startswith("forward")) +
          f"; training step {out['train_step_ms_per_cloud_b32']:.1f} ms/cloud at batch 32")
    return out


def sampling_figures(quick: bool) -> dict:
    out = {}
    for b in ((1, 32) if quick else (1, 128)):
        x = clouds(b)
        out[f"fps_ms_per_cloud_b{b}"] = 1e3 * timed(lambda: farthest_point_sample(x, 512),
                                                    3 if b == 1 else 1) / b
        centres = gather_points(x, farthest_point_sample(x, 512))
        out[f"ball_query_ms_per_cloud_b{b}"] = 1e3 * timed(
            lambda: ball_query(x, centres, 0.1, 32), 3 if b == 1 else 1) / b
        print(f"batch {b:3d}: farthest point sampling 2048 -> 512 "
              f"{out[f'fps_ms_per_cloud_b{b}']:.2f} ms/cloud, ball query (512 centres, r 0.1, "
              f"k 32) {out[f'ball_query_ms_per_cloud_b{b}']:.2f} ms/cloud")
    return out


def default_ckpt() -> Path | None:
    found = sorted((ROOT / "logs" / "pc2cad0001" / "train" / "checkpoints").glob("epoch_*.ckpt"),
                   key=os.path.getmtime)
    return found[-1] if found else None


def make_inputs(folder: Path, n_files: int) -> list[Path]:
    """Meshes (.stl) and scans (.ply) of procedural models, at other scales and places."""
    import trimesh

    from deepcad_lit.cad import parse_json
    from deepcad_lit.cad.points import to_trimesh
    from deepcad_lit.cad.solid import build_solid
    from deepcad_lit.data import procedural as P

    rng = np.random.default_rng(0)
    files, i = [], 0
    while len(files) < n_files:
        doc = P.generate_model(P.model_rng(7, i))
        i += 1
        mesh = to_trimesh(build_solid(parse_json(doc, f"model {i}").to_vector()))
        mesh.apply_scale(float(rng.uniform(10, 100)))
        mesh.apply_translation(rng.uniform(-50, 50, 3))
        if len(files) % 2 == 0:
            path = folder / f"model{i:03d}.stl"
            mesh.export(path)
        else:
            path = folder / f"scan{i:03d}.ply"
            trimesh.PointCloud(trimesh.sample.sample_surface(mesh, 4000, seed=i)[0]).export(path)
        files.append(path)
    return files


def end_to_end(ckpt: Path, n_files: int) -> dict:
    from deepcad_lit.tasks.pc2cad import load_model, pc2cad

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "in").mkdir()
        files = make_inputs(tmp / "in", n_files)
        model = load_model(ckpt)
        t0 = time.perf_counter()
        items = pc2cad(model, files, tmp / "out", ckpt=str(ckpt), workers=1, progress=False)
        seconds = time.perf_counter() - t0
        done = sum(it.status == "done" for it in items)
        env = {**os.environ, "DEEPCAD_ROOT": str(ROOT)}
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "deepcad_lit", "task=pc2cad",
                               f"input={files[0]}", f"ckpt={ckpt}", "workers=1",
                               "progress=false", f"hydra.run.dir={tmp / 'cli'}"],
                              cwd=ROOT, env=env, capture_output=True, text=True)
        cli = time.perf_counter() - t0
    out = {"files": n_files, "solids": done, "seconds_per_file_in_process": seconds / n_files,
           "seconds_cli_one_file": cli, "cli_ok": proc.returncode == 0}
    print(f"task=pc2cad: {seconds / n_files:.2f} s/file in process over {n_files} files "
          f"({done} with a solid), {cli:.1f} s for one file through the CLI (a fresh process)"
          + ("" if proc.returncode == 0 else f" -- the CLI failed: {proc.stderr[-500:]}"))
    return out


# --- the recipe's training step, the torch loops against the compiled ones ------------------

def compose(overrides) -> "DictConfig":  # noqa: F821
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("config", overrides=[f"paths.root_dir={ROOT}", *overrides])


def recipe_models(n: int, rng_seed: int = 0) -> tuple[dict, dict, str]:
    """({id: release vector}, {id: what the cloud sampler builds}, source): the first ``n``
    models of ../shared/data's cad_json/0001 within the limits (the recipe's data), or
    procedural models where it is absent."""
    from deepcad_lit.cad import CADError, load_json
    folder = SHARED / "deepcad" / "cad_json" / "0001"
    vectors, items = {}, {}
    if folder.is_dir():
        for path in sorted(folder.glob("*.json")):
            try:
                vec = load_json(path).to_vector()
            except (CADError, ValueError):
                continue                   # beyond the limits: not in the dataset
            vectors[f"0001/{path.stem}"], items[f"0001/{path.stem}"] = vec, str(path)
            if len(vectors) == n:
                return vectors, items, "json"
    from deepcad_lit.cad import parse_json
    from deepcad_lit.data import procedural as PG
    i = 0
    while len(vectors) < n:
        vec = parse_json(PG.generate_model(PG.model_rng(rng_seed, i)), f"model {i}").to_vector()
        vectors[f"procedural/{i:06d}"] = items[f"procedural/{i:06d}"] = vec
        i += 1
    return vectors, items, "vec"


class _VectorDict(dict):
    def get(self, mid):                    # the VectorStore interface the dataset reads
        return self[mid]


def recipe_setup(tmp: Path, ae_ckpt: Path | None, n_models: int):
    """The recipe's module (a fresh encoder against the frozen autoencoder ``ae_ckpt``, or
    an untrained one of the autoencoder recipe's network: the cost is the network's), its
    optimiser and clipping, and an endless iterator of training batches drawn as the
    recipe's DataLoader draws them (the same cached-cloud pool, perturbation and scan-like
    corruptions, a new draw each epoch, in the training process: data.num_workers 0)."""
    import hydra
    import lightning as L
    from torch.utils.data import DataLoader

    from deepcad_lit.data.datamodule import CADDataModule
    from deepcad_lit.data.dataset import CADVectorDataset, CollateVectors, SeededSampler
    from deepcad_lit.data.pointclouds import PointCloudStore, build_point_cache
    from deepcad_lit.lit import PointCloudEncoderModule

    cfg = compose([*RECIPE, "ae_ckpt=unused"])
    if ae_ckpt is None:
        torch.manual_seed(0)
        ae = hydra.utils.instantiate(compose(AE_RECIPE).model)
        trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False,
                            default_root_dir=tmp)
        trainer.strategy.connect(ae)
        ae_ckpt = tmp / "ae.ckpt"
        trainer.save_checkpoint(ae_ckpt)
    from omegaconf import OmegaConf
    opts = OmegaConf.to_container(cfg.points, resolve=True)
    datamodule = CADDataModule(root=str(tmp), points={k: v for k, v in opts.items()
                                                      if k != "mix"})
    vectors, items, source = recipe_models(n_models)
    cache = tmp / f"points_{source}_{int(opts['n'])}.h5"
    report = build_point_cache(cache, items, n_points=int(opts["n"]), source=source,
                               seed=int(opts["seed"]), workers=None)
    clouds = PointCloudStore(cache)
    ids = [mid for mid in vectors if mid in clouds]
    torch.manual_seed(1)
    enc = cfg.encoder
    module = PointCloudEncoderModule(
        str(ae_ckpt), net=hydra.utils.instantiate(enc.net),
        optimizer=hydra.utils.instantiate(enc.optimizer), decoder_loss=float(enc.decoder_loss),
        validity_weight=float(enc.validity_weight), cloud_frame=opts["frame"])
    module.log = lambda *a, **k: None          # Lightning's logging: the same on both paths
    rep = module.ae.representation
    dataset = CADVectorDataset(_VectorDict(vectors), ids, rep, seed=int(cfg.seed),
                               points=clouds, perturbation=datamodule.perturbation("train"))
    sampler = SeededSampler(len(dataset), shuffle=True, seed=int(cfg.seed),
                            item_seeds=dataset.random_points)
    loader = DataLoader(dataset, batch_size=int(cfg.batch_size), sampler=sampler,
                        collate_fn=CollateVectors(rep.n_args, bool(rep.quantized)),
                        num_workers=0, drop_last=True)

    def batches():
        for epoch in range(10 ** 9):
            sampler.set_epoch(epoch)
            yield from loader
    info = {"batch_size": int(cfg.batch_size), "models": len(ids), "clouds": source,
            "cache_seconds": round(report.seconds, 1), "ae_ckpt": str(ae_ckpt),
            "ae_trained": ae_ckpt != tmp / "ae.ckpt",
            "clip": cfg.trainer.get("gradient_clip_val"),
            "net": dict(module.net.config), "decoder_loss": float(enc.decoder_loss),
            "lr": float(enc.optimizer.lr)}
    return module, batches(), info


class StepTimer:
    """Wall time by part of a training step (module-level functions wrapped while on)."""
    PARTS = ("data", "fps", "ball_query", "gather", "encoder_forward_rest", "decoder_forward",
             "decoder_backward", "encoder_backward", "clip_and_optimizer")

    def __init__(self):
        self.t = dict.fromkeys(self.PARTS, 0.0)
        self.steps = 0

    @contextlib.contextmanager
    def watching(self, module):
        saved = {name: getattr(P, name) for name in
                 ("farthest_point_sample", "ball_query", "gather_points")}
        parts = {"farthest_point_sample": "fps", "ball_query": "ball_query",
                 "gather_points": "gather"}
        for name, fn in saved.items():
            setattr(P, name, self._timed(parts[name], fn))
        decoder_terms = module.decoder_terms
        module.decoder_terms = self._timed("decoder_forward", decoder_terms)
        try:
            yield
        finally:
            for name, fn in saved.items():
                setattr(P, name, fn)
            del module.decoder_terms

    def _timed(self, part, fn):
        def wrapped(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.t[part] += time.perf_counter() - t0
        return wrapped

    def per_step_ms(self) -> dict:
        return {k: round(1e3 * v / max(1, self.steps), 2) for k, v in self.t.items()}


def train_step(module, optimizer, batch, clip, timer: StepTimer | None = None):
    """One step as Lightning's loop makes it with the recipe's trainer: zero the gradients,
    ``training_step`` (encoder -> z_hat, MSE to the memoised z, + the frozen decoder's
    cross-entropy), backward, clip the gradient norm, Adam. With ``timer``: by part (the
    backward split where z_hat's gradient is complete: the decoder's part before it)."""
    optimizer.zero_grad()
    if timer is None:
        loss = module.training_step(batch, 0)
        loss.backward()
        if clip:
            torch.nn.utils.clip_grad_norm_(module.net.parameters(), float(clip))
        optimizer.step()
        return loss.detach()
    marks = {}
    forward = module.net.forward

    def net_forward(x):
        t0 = time.perf_counter()
        before = sum(timer.t[p] for p in ("fps", "ball_query", "gather"))
        z = forward(x)
        inner = sum(timer.t[p] for p in ("fps", "ball_query", "gather")) - before
        timer.t["encoder_forward_rest"] += time.perf_counter() - t0 - inner
        def mark(grad):
            marks.setdefault("z_grad", time.perf_counter())
        z.register_hook(mark)
        return z
    module.net.forward = net_forward
    try:
        with timer.watching(module):
            loss = module.training_step(batch, 0)
        t0 = time.perf_counter()
        loss.backward()
        t1 = time.perf_counter()
        timer.t["decoder_backward"] += marks.get("z_grad", t0) - t0
        timer.t["encoder_backward"] += t1 - marks.get("z_grad", t0)
        if clip:
            torch.nn.utils.clip_grad_norm_(module.net.parameters(), float(clip))
        optimizer.step()
        timer.t["clip_and_optimizer"] += time.perf_counter() - t1
    finally:
        del module.net.forward
    timer.steps += 1
    return loss.detach()


def level_inputs(net, cloud: torch.Tensor) -> list[tuple[torch.Tensor, int, float, int]]:
    """(xyz, n_centres, radius, k) of each set abstraction level for ``cloud`` (torch loops)."""
    out, xyz = [], cloud[..., :3].contiguous()
    with torch.no_grad(), P.torch_loops():
        for level in net.levels:
            if level.n_centres is None:
                break
            out.append((xyz, level.n_centres, level.radius, level.k))
            xyz = gather_points(xyz, farthest_point_sample(xyz, level.n_centres))
    return out


def compare_outputs(module, batch) -> dict:
    """The two paths on one batch from the same weights: FPS indices and ball query
    neighbours of every level equal, the step's loss and z_hat to rounding."""
    fps_equal = ball_equal = True
    for xyz, n, radius, k in level_inputs(module.net, batch["points"]):
        with P.torch_loops():
            idx_ref = farthest_point_sample(xyz, n)
            centres = gather_points(xyz, idx_ref)
            ball_ref = ball_query(xyz, centres, radius, k)
        fps_equal &= torch.equal(farthest_point_sample(xyz, n), idx_ref)
        ball_equal &= torch.equal(ball_query(xyz, centres, radius, k), ball_ref)
    losses, z = [], []
    for ctx in (P.torch_loops, contextlib.nullcontext):
        trial = copy.deepcopy(module)
        with ctx():
            z.append(trial(batch["points"]).detach())
            losses.append(float(trial.training_step(batch, 0).detach()))
    return {"fps_indices_equal": bool(fps_equal), "ball_query_equal": bool(ball_equal),
            "loss_old": losses[0], "loss_new": losses[1],
            "loss_abs_diff": abs(losses[0] - losses[1]),
            "z_hat_max_abs_diff": float((z[0] - z[1]).abs().max())}


LEVERS = (("torch loops (old)", P.TORCH_LOOPS),
          ("+ compiled FPS", P.Paths(True, False, False, False, False)),
          ("+ compiled ball query", P.Paths(True, True, False, False, False)),
          ("+ ReLU on the (rows, C) output", P.Paths(True, True, True, False, False)),
          ("+ first Linear before grouping (new)", P.Paths()),
          ("new + max pooling by max, not amax", P.Paths(max_pool_first=True)))


def lever_figures(module, batch, clip, steps: int) -> list[dict]:
    """The training step on one fixed batch (no data loading: the compute alone) with each
    lever of :data:`LEVERS` added in turn, then the default with each level's MLP compiled by
    torch.compile (its compile time beside) and under bf16 autocast (emulated where the CPU
    has no bf16 units: measured, not used)."""
    def run(m, ctx, n):
        optimizer = m.configure_optimizers()
        first = time.perf_counter()
        with ctx():
            train_step(m, optimizer, batch, clip)
        first = time.perf_counter() - first
        times = []
        for _ in range(n):
            with ctx():
                t0 = time.perf_counter()
                train_step(m, optimizer, batch, clip)
                times.append(time.perf_counter() - t0)
        return 1e3 * float(np.median(times)), first

    rows = []
    for name, paths in LEVERS:
        ms, _ = run(copy.deepcopy(module), lambda p=paths: P.using(p), steps)
        rows.append({"lever": name, "ms_per_step": round(ms, 1)})
    compiled = copy.deepcopy(module)
    try:
        for level in compiled.net.levels:          # the method: the level indexes its MLP
            level.mlp.forward = torch.compile(level.mlp.forward, dynamic=False)
        ms, first = run(compiled, contextlib.nullcontext, steps)
        rows.append({"lever": "new + torch.compile of each level's MLP",
                     "ms_per_step": round(ms, 1), "compile_seconds": round(first, 1)})
    except Exception as e:                         # no C++ compiler, an unsupported op
        rows.append({"lever": "new + torch.compile of each level's MLP",
                     "failed": f"{type(e).__name__}: {str(e)[:200]}"})
    ms, _ = run(copy.deepcopy(module),
                lambda: torch.autocast("cpu", dtype=torch.bfloat16), max(2, steps // 2))
    rows.append({"lever": "new + bf16 autocast", "ms_per_step": round(ms, 1),
                 "native_bf16": cpu_bf16_units()})
    base = rows[0]["ms_per_step"]
    for row in rows:
        if "ms_per_step" in row:
            row["speedup"] = round(base / row["ms_per_step"], 2)
    print("  levers (one fixed batch, no data loading; ms per step, x the torch loops):")
    for row in rows:
        extra = (f", compiled in {row['compile_seconds']:.0f} s" if "compile_seconds" in row
                 else f" -- {row['failed']}" if "failed" in row else "")
        fig = (f"{row['ms_per_step']:8.1f} ms {row['speedup']:5.2f}x" if "ms_per_step" in row
               else " " * 17)
        print(f"    {row['lever']:42s} {fig}{extra}")
    return rows


def recipe_step_figures(steps: int, ae_ckpt: Path | None, profile: bool, levers: bool
                        ) -> dict:
    """The recipe's training step (data loading included), the torch loops (``old``, the
    code as it was: :func:`deepcad_lit.models.pointnet2.torch_loops`) against the compiled
    ones and the grouped first layer (``new``): the same weights, the same batches, taking
    turns step by step."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        module, batches, info = recipe_setup(Path(tmp), ae_ckpt, 2 * 32)
        setup_s = time.perf_counter() - t0
        kernel_t0 = time.perf_counter()
        kernel = P.native_kernel()
        info["kernel"] = ("numba" if kernel is not None
                          else f"unavailable: {P.native_unavailable_reason}")
        info["kernel_load_s"] = round(time.perf_counter() - kernel_t0, 2)
        module.train()
        first = next(batches)
        module.target(first)                        # the z of every id, memoised as in a run
        check = compare_outputs(module, first)
        paths = {"old": (copy.deepcopy(module), P.torch_loops),
                 "new": (copy.deepcopy(module), contextlib.nullcontext)}
        optimizers = {name: m.configure_optimizers() for name, (m, _) in paths.items()}
        for name, (m, ctx) in paths.items():        # warm-up: one step each
            with ctx():
                m.target(first)
                train_step(m, optimizers[name], first, info["clip"])
        times = {name: [] for name in paths}
        for _ in range(steps):
            for name, (m, ctx) in paths.items():
                with ctx():
                    t0 = time.perf_counter()
                    batch = next(batches)
                    train_step(m, optimizers[name], batch, info["clip"])
                    times[name].append(time.perf_counter() - t0)
        out = {"setup": info, "setup_seconds": round(setup_s, 1), "check": check,
               "steps": steps}
        for name in paths:
            out[f"ms_per_step_{name}"] = round(1e3 * float(np.median(times[name])), 1)
            out[f"ms_per_step_{name}_min"] = round(1e3 * min(times[name]), 1)
        out["speedup"] = round(out["ms_per_step_old"] / out["ms_per_step_new"], 2)
        if profile:
            for name, (m, ctx) in paths.items():
                timer = StepTimer()
                for _ in range(max(2, steps // 2)):
                    with ctx():
                        t0 = time.perf_counter()
                        batch = next(batches)
                        timer.t["data"] += time.perf_counter() - t0
                        train_step(m, optimizers[name], batch, info["clip"], timer)
                out[f"profile_{name}"] = timer.per_step_ms()
    print(f"recipe training step ({' '.join(RECIPE[1:2])}, batch {info['batch_size']}, "
          f"{info['models']} models of {info['clouds']} clouds, autoencoder "
          f"{'trained' if info['ae_trained'] else 'untrained (the recipe network)'}; "
          f"compiled loops: {info['kernel']}):")
    print(f"  old (torch loops) {out['ms_per_step_old']:.1f} ms/step, new "
          f"{out['ms_per_step_new']:.1f} ms/step (medians of {steps}): {out['speedup']:.2f}x")
    print(f"  outputs: FPS indices equal {check['fps_indices_equal']}, ball query equal "
          f"{check['ball_query_equal']}, loss {check['loss_old']:.6f} / {check['loss_new']:.6f} "
          f"(|diff| {check['loss_abs_diff']:.1e}), z_hat max |diff| "
          f"{check['z_hat_max_abs_diff']:.1e}")
    if profile:
        print(f"  {'ms per step':24s} {'old':>9s} {'new':>9s}")
        for part in StepTimer.PARTS:
            print(f"  {part:24s} {out['profile_old'][part]:9.1f} {out['profile_new'][part]:9.1f}")
        print(f"  {'sum':24s} {sum(out['profile_old'].values()):9.1f} "
              f"{sum(out['profile_new'].values()):9.1f}")
    if levers:
        out["levers"] = lever_figures(module, first, info["clip"], steps)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1],
                    help="torch threads; several: the recipe step at each (the other "
                         "sections at the first)")
    ap.add_argument("--ckpt", type=Path, default=None)
    ap.add_argument("--files", type=int, default=6)
    ap.add_argument("--quick", action="store_true", help="batch 32 instead of 128")
    ap.add_argument("--step-only", action="store_true",
                    help="only the recipe's training step, old against new")
    ap.add_argument("--steps", type=int, default=8,
                    help="timed training steps of each path (taking turns)")
    ap.add_argument("--profile", action="store_true",
                    help="the training step's time by part, both paths")
    ap.add_argument("--levers", action="store_true",
                    help="the training step with each lever added in turn, torch.compile "
                         "and bf16 autocast")
    ap.add_argument("--ae", type=Path, default=None,
                    help="a trained autoencoder checkpoint for the recipe step (default: an "
                         "untrained one of the autoencoder recipe's network)")
    args = ap.parse_args()
    allocator = keep_freed_memory()       # as python -m deepcad_lit runs every task
    print(f"CPU: {cpu_name()}; torch {torch.__version__}; glibc allocator keeping freed "
          f"memory: {allocator}")
    result = {"cpu": cpu_name(), "torch": torch.__version__, "keep_freed_memory": allocator,
              "recipe_step": {}}
    for threads in args.threads:
        torch.set_num_threads(threads)
        print(f"-- {torch.get_num_threads()} thread(s)")
        result["recipe_step"][str(threads)] = recipe_step_figures(args.steps, args.ae,
                                                                  args.profile, args.levers)
    if args.step_only:
        print(json.dumps(result))
        return
    torch.set_num_threads(args.threads[0])
    result["threads"] = torch.get_num_threads()
    result["encoder_paper"] = encoder_figures("paper", PAPER, args.quick)
    result["encoder_cpu"] = encoder_figures("cpu", CPU, args.quick)
    result["sampling"] = sampling_figures(args.quick)
    ckpt = args.ckpt or default_ckpt()
    if ckpt is None:
        print("task=pc2cad: skipped (no checkpoint: --ckpt PATH)")
    else:
        result["pc2cad"] = end_to_end(ckpt, args.files)
        result["pc2cad"]["ckpt"] = str(ckpt)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
