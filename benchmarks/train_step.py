"""Training and inference throughput of the autoencoder on CPU, against a textbook baseline.

    .venv/bin/python benchmarks/train_step.py [--threads 2] [--batches 64 256] [--steps 4]
                                              [--precision fp32 bf16] [--no-baseline]

Prints, for the paper's configuration: the parameter count; training sequences/s (forward +
eq. 3 + backward + clipping + Adam step) per batch size and precision; inference sequences/s
(encode + argmax decode) at batch 256. The same figures for ``baseline``: the same
architecture written the direct way with torch's stock layers, as the release does -- the
16-parameter embedding applied row by row (W_a flat(W_b delta), 64-wide as the release's, 5.9M
parameters like it), ``nn.TransformerEncoder`` over all 60 rows with a key padding mask and
attention dropout, ``nn.TransformerDecoder`` with z as a one-token memory, the full 60 x 16 x
257 parameter head scored through a mask, a for-loop Adam. The ratio of the two on the same
machine is the speed-up; absolute figures depend on the machine and its load.

bf16 runs under ``torch.autocast("cpu", dtype=torch.bfloat16)`` (what
``trainer.precision=bf16-mixed`` does); it is skipped, with a note, on CPUs without native
bf16 matrix units (AMX or AVX512-BF16), where bf16 matmuls are emulated and far slower.

Batches are real models of ../shared/data (folder 0001: the real length distribution matters,
the encoder packs the rows and the loss reads only used parameters) or, where it is absent,
random sequences of random lengths.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import nn

from deepcad_lit.cad import CADError, load_json, macro
from deepcad_lit.lit import CADAutoencoder
from deepcad_lit.models import CADLoss, CADTransformer, valid_rows

SHARED = Path(os.environ.get("DEEPCAD_SHARED",
                             Path(__file__).resolve().parents[2] / "shared" / "data"))


def real_vectors(limit: int = 600) -> np.ndarray | None:
    """Up to ``limit`` padded release vectors (N, 60, 17) from ../shared/data, or None."""
    folder = SHARED / "deepcad" / "cad_json" / "0001"
    if not folder.is_dir():
        return None
    vecs = []
    for path in sorted(folder.glob("*.json")):
        try:
            vecs.append(macro.pad_vector(load_json(path).to_vector()))
        except (CADError, ValueError):
            continue                      # beyond the limits or unsupported: not in the dataset
        if len(vecs) == limit:
            break
    return np.stack(vecs)


def random_vectors(n: int, rng: np.random.Generator) -> np.ndarray:
    """Random sequences of 4..60 rows: curve and SOL rows ending in Ext, then EOS."""
    out = np.full((n, macro.MAX_TOTAL_LEN, macro.N_COLS), macro.PAD_VAL, dtype=np.int64)
    out[:, :, 0] = macro.EOS_IDX
    for i, length in enumerate(rng.integers(4, macro.MAX_TOTAL_LEN + 1, n)):
        cmd = rng.choice([macro.LINE_IDX, macro.ARC_IDX, macro.CIRCLE_IDX, macro.SOL_IDX],
                         size=length - 1)
        cmd[-1] = macro.EXT_IDX
        used = macro.CMD_ARGS_MASK[cmd]
        rows = np.full((length - 1, macro.N_ARGS), macro.PAD_VAL)
        rows[used] = rng.integers(0, macro.ARGS_DIM, used.sum())
        out[i, : length - 1, 0], out[i, : length - 1, 1:] = cmd, rows
    return out


class TextbookAutoencoder(nn.Module):
    """The baseline: the paper's architecture the direct way, with torch's stock layers."""

    def __init__(self, d_model=256, n_heads=8, n_layers=4, dim_ff=512, dropout=0.1,
                 arg_embed_dim=64, n_args=macro.N_ARGS, n_classes=macro.ARGS_N_CLASSES,
                 max_len=macro.MAX_TOTAL_LEN):
        super().__init__()
        self.n_args, self.n_classes = n_args, n_classes
        self.cmd = nn.Embedding(macro.N_COMMANDS, d_model)
        self.arg = nn.Embedding(n_classes, arg_embed_dim)
        self.arg_proj = nn.Linear(n_args * arg_embed_dim, d_model)
        self.pos = nn.Embedding(max_len, d_model)
        self.encoder = nn.TransformerEncoder(nn.TransformerEncoderLayer(
            d_model, n_heads, dim_ff, dropout, batch_first=True), n_layers,
            enable_nested_tensor=False)
        self.bottleneck = nn.Linear(d_model, d_model)
        self.queries = nn.Parameter(torch.randn(max_len, d_model))
        self.decoder = nn.TransformerDecoder(nn.TransformerDecoderLayer(
            d_model, n_heads, dim_ff, dropout, batch_first=True), n_layers)
        self.cmd_head = nn.Linear(d_model, macro.N_COMMANDS)
        self.args_head = nn.Linear(d_model, n_args * n_classes)

    def encode(self, command, args):
        rows = valid_rows(command)
        x = (self.cmd(command) + self.arg_proj(self.arg(args + 1).flatten(-2))
             + self.pos(torch.arange(command.shape[1])))
        x = self.encoder(x, src_key_padding_mask=~rows)
        w = rows.unsqueeze(-1).to(x.dtype)
        return torch.tanh(self.bottleneck((x * w).sum(1) / w.sum(1)))

    def forward(self, command, args):
        z = self.encode(command, args)
        h = self.decoder(self.queries.expand(len(z), -1, -1), z.unsqueeze(1))
        return self.cmd_head(h), self.args_head(h).unflatten(-1, (self.n_args, self.n_classes))

    @torch.no_grad()
    def reconstruct(self, command, args):
        cmd_logits, args_logits = self(command, args)
        return cmd_logits.argmax(-1), args_logits.argmax(-1) - 1


def batches(vecs: np.ndarray, batch: int, n: int, rng: np.random.Generator):
    for _ in range(n):
        v = torch.from_numpy(vecs[rng.integers(0, len(vecs), batch)]).long()
        yield v[..., 0], v[..., 1:]


def native_bf16() -> bool:
    """Whether this CPU has bf16 matrix units (AMX or AVX512-BF16)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(f in flags.split() for f in ("amx_bf16", "avx512_bf16"))


def autocast(precision: str):
    if precision == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


class TrainStep:
    """One training step of a network (forward, eq. 3, backward, clipping, Adam). Ours runs
    the LightningModule's own training computation (``CADAutoencoder.model_step``)."""

    def __init__(self, net: nn.Module, loss_fn: CADLoss):
        self.net, self.loss_fn = net, loss_fn
        self.baseline = isinstance(net, TextbookAutoencoder)
        self.opt = torch.optim.Adam(net.parameters(), lr=1e-4, fused=not self.baseline)
        self.module = None if self.baseline else CADAutoencoder(net, representation="ours")

    def __call__(self, cmd: torch.Tensor, args: torch.Tensor, precision: str) -> None:
        self.net.train()
        with autocast(precision):
            if self.baseline:
                cmd_logits, args_out = self.net(cmd, args)
                losses = self.loss_fn(cmd_logits, args_out, cmd, args)
            else:
                losses = self.module.model_step({"command": cmd, "args": args},
                                                rows_only=True).losses
        self.opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
        self.opt.step()


@torch.no_grad()
def infer_step(net: nn.Module, cmd: torch.Tensor, args: torch.Tensor, precision: str) -> None:
    net.eval()
    with autocast(precision):
        if isinstance(net, TextbookAutoencoder):
            net.reconstruct(cmd, args)
        else:
            net.predict(net.encode(cmd, args), torch.as_tensor(macro.CMD_ARGS_MASK))


def interleaved_rates(steps: dict, vecs, batch: int, n: int, precision: str, rng) -> dict:
    """Sequences/s of each ``name -> step(cmd, args, precision)``: the steps take turns on the
    same batches, after one warm-up each, and the median step time counts (a shared machine's
    load spikes then hit both alike)."""
    times: dict[str, list[float]] = {name: [] for name in steps}
    for i, (cmd, args) in enumerate(batches(vecs, batch, n + 1, rng)):
        for name, step in steps.items():
            t0 = time.perf_counter()
            step(cmd, args, precision)
            if i:
                times[name].append(time.perf_counter() - t0)
    return {name: batch / float(np.median(t)) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"],
                        choices=["fp32", "bf16"])
    parser.add_argument("--no-baseline", action="store_true")
    parser.add_argument("--force-bf16", action="store_true",
                        help="time bf16 even without native bf16 units")
    ns = parser.parse_args()
    torch.set_num_threads(ns.threads)
    rng = np.random.default_rng(0)
    vecs = real_vectors()
    source = f"{len(vecs)} real models" if vecs is not None else "random sequences"
    if vecs is None:
        vecs = random_vectors(512, rng)
    lengths = valid_rows(torch.from_numpy(vecs[..., 0])).sum(1).float()
    print(f"torch {torch.__version__}, {ns.threads} threads, "
          f"cpu {torch.backends.cpu.get_cpu_capability()}, native bf16: {native_bf16()}; "
          f"data: {source}, mean length {lengths.mean():.1f} rows")
    torch.manual_seed(0)
    nets = {"ours": CADTransformer()}
    if not ns.no_baseline:
        nets["baseline"] = TextbookAutoencoder()
    loss_fn = CADLoss(macro.CMD_ARGS_MASK, beta=2.0)
    for name, net in nets.items():
        print(f"{name}: {sum(p.numel() for p in net.parameters()):,} parameters")
    train_steps = {name: TrainStep(net, loss_fn) for name, net in nets.items()}
    infer_steps = {name: partial(infer_step, net) for name, net in nets.items()}
    for precision in ns.precision:
        if precision == "bf16" and not (native_bf16() or ns.force_bf16):
            print("bf16: skipped (no AMX / AVX512-BF16 on this CPU: bf16 matmuls are emulated "
                  "here; --force-bf16 times them anyway)")
            continue
        for batch in ns.batches:
            rates = interleaved_rates(train_steps, vecs, batch, ns.steps, precision, rng)
            _print("train", precision, batch, rates)
        rates = interleaved_rates(infer_steps, vecs, 256, ns.steps, precision, rng)
        _print("infer", precision, 256, rates)


def _print(what: str, precision: str, batch: int, rates: dict[str, float]) -> None:
    line = ", ".join(f"{name} {r:7.1f} seq/s" for name, r in rates.items())
    if "baseline" in rates:
        line += f"  (x{rates['ours'] / rates['baseline']:.2f})"
    print(f"{what} {precision} batch {batch:4d}: {line}", flush=True)


if __name__ == "__main__":
    main()
