"""Training and inference throughput of the autoencoder on CPU, against a textbook baseline.

    .venv/bin/python benchmarks/train_step.py [--threads 2] [--batches 64 256] [--steps 4]
                                              [--precision auto|fp32|bf16] [--loss-steps 200]

Prints, for the paper's configuration (``ours``) and the release's network
(``release``, ``model=autoencoder_release``: the same levers, its pre-norm blocks and attention
dropout): the parameter count; training sequences/s (forward +
eq. 3 + backward + clipping + Adam step) per batch size; inference sequences/s (encode +
argmax decode) at batch 256 -- ours in the precision that ``trainer.precision=auto`` picks on
this machine (bf16-mixed where the CPU has AMX / AVX512-BF16 and a probe finds it faster, see
``deepcad_lit.lit.precision``; also ours in fp32 then), and ``baseline`` in fp32: the same
architecture written the direct way with torch's stock layers, as the release does -- the
16-parameter embedding applied row by row (W_a flat(W_b delta), 64-wide as the release's, 5.9M
parameters like it), ``nn.TransformerEncoder`` over all 60 rows with a key padding mask and
attention dropout, ``nn.TransformerDecoder`` with z as a one-token memory, the full 60 x 16 x
257 parameter head scored through a mask, a for-loop Adam. All variants take turns on the same
batches; the ratio ours / baseline is the speed-up (absolute figures depend on the machine and
its load). ``--loss-steps N`` trains N steps from the same weights in fp32 (two seeds: the
noise) and in ours' precision, and prints the losses: bf16 must learn what fp32 learns.

Batches are real models of ../shared/data (folder 0001: the real length distribution matters,
the encoder packs the rows and the loss reads only used parameters) or, where it is absent,
random sequences of random lengths. The last line is one JSON object of the figures
(``train_ratio_b64``, ``train_ratio_b256``, ``infer_ratio``, the release network's
``train_ratio_release_b64``, ``train_ratio_release_b256``, ``infer_ratio_release``, ``cpu``,
``native_bf16``, ``precision``, ...).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import nn

from deepcad_lit.cad import CADError, load_json, macro
from deepcad_lit.lit import CADAutoencoder
from deepcad_lit.lit.precision import inference_copy, resolve
from deepcad_lit.machine import cpu_bf16_units, cpu_name
from deepcad_lit.models import CADLoss, CADTransformer, ReleaseCADTransformer, valid_rows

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
    return cpu_bf16_units() is not None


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


def interleaved_rates(steps: dict, vecs, batch: int, n: int, rng) -> dict:
    """Sequences/s of each ``name -> step(cmd, args)``: the steps take turns on the same
    batches, after one warm-up each, and the median step time counts (a shared machine's load
    spikes then hit all alike)."""
    times: dict[str, list[float]] = {name: [] for name in steps}
    for i, (cmd, args) in enumerate(batches(vecs, batch, n + 1, rng)):
        for name, step in steps.items():
            t0 = time.perf_counter()
            step(cmd, args)
            if i:
                times[name].append(time.perf_counter() - t0)
    return {name: batch / float(np.median(t)) for name, t in times.items()}


def loss_after(vecs, precision: str, steps: int, batch: int, seed: int) -> float:
    """Our network trained ``steps`` steps from seed 0's weights on seed ``seed``'s batches
    and dropout; the mean loss of the last 20 steps (fp32 evaluation of the same batches)."""
    torch.manual_seed(0)
    net = CADTransformer()
    step = TrainStep(net, CADLoss(macro.CMD_ARGS_MASK, beta=2.0))
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    tail = []
    for i, (cmd, args) in enumerate(batches(vecs, batch, steps, rng)):
        step(cmd, args, precision)
        if i >= steps - 20:
            net.eval()
            with torch.no_grad():
                out = step.module.model_step({"command": cmd, "args": args}, rows_only=True)
            tail.append(float(out.losses["loss"]))
    return float(np.mean(tail))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--loss-steps", type=int, default=0,
                        help="also train N steps in fp32 (twice, two seeds: the noise) and in "
                             "the chosen precision, and compare the losses")
    parser.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                        help="ours: auto = what trainer.precision=auto picks on this machine")
    ns = parser.parse_args()
    torch.set_num_threads(ns.threads)
    rng = np.random.default_rng(0)
    vecs = real_vectors()
    source = f"{len(vecs)} real models" if vecs is not None else "random sequences"
    if vecs is None:
        vecs = random_vectors(512, rng)
    lengths = valid_rows(torch.from_numpy(vecs[..., 0])).sum(1).float()
    if ns.precision == "auto":
        chosen, why = resolve("auto", "cpu")
        precision = "bf16" if chosen.startswith("bf16") else "fp32"
    else:
        precision, why = ns.precision, "as asked"
    cpu = cpu_name()
    print(f"cpu: {cpu}; torch {torch.__version__}, {ns.threads} threads, "
          f"capability {torch.backends.cpu.get_cpu_capability()}, native bf16: {native_bf16()}; "
          f"data: {source}, mean length {lengths.mean():.1f} rows")
    print(f"ours runs {precision} ({why}); the baseline runs fp32, as the release trains")
    torch.manual_seed(0)
    ours, base = CADTransformer(), TextbookAutoencoder()
    release = ReleaseCADTransformer()        # model=autoencoder_release, the same levers
    loss_fn = CADLoss(macro.CMD_ARGS_MASK, beta=2.0)
    for name, net in (("ours", ours), ("release", release), ("baseline", base)):
        print(f"{name}: {sum(p.numel() for p in net.parameters()):,} parameters")
    train = {"ours": TrainStep(ours, loss_fn), "release": TrainStep(release, loss_fn),
             "baseline": TrainStep(base, loss_fn)}
    figures: dict = {"cpu": cpu, "native_bf16": native_bf16(), "precision": precision,
                     "threads": ns.threads}

    def variants(kind: str) -> dict:
        run = train if kind == "train" else {
            n: partial(infer_step, net)
            for n, net in (("ours", ours), ("release", release), ("baseline", base))}
        out = {f"ours {precision}": partial(run["ours"], precision=precision),
               f"release {precision}": partial(run["release"], precision=precision),
               "baseline fp32": partial(run["baseline"], precision="fp32")}
        if precision != "fp32":
            out["ours fp32"] = partial(run["ours"], precision="fp32")
            if kind == "infer":   # bf16 weights, no autocast (lit.precision.inference_copy)
                out["ours bf16 weights"] = partial(infer_step, inference_copy(ours, "bf16"),
                                                   precision="fp32")
        return out

    for batch in ns.batches:
        rates = interleaved_rates(variants("train"), vecs, batch, ns.steps, rng)
        figures[f"train_ratio_b{batch}"] = _print("train", batch, rates, precision)
        figures[f"train_seq_per_s_b{batch}"] = round(rates[f"ours {precision}"], 1)
        figures[f"train_ratio_release_b{batch}"] = _ratio(rates, f"release {precision}")
        figures[f"train_release_seq_per_s_b{batch}"] = round(rates[f"release {precision}"], 1)
    rates = interleaved_rates(variants("infer"), vecs, 256, ns.steps, rng)
    figures["infer_ratio_autocast"] = _print("infer", 256, rates, precision)
    figures["infer_ratio_release"] = _ratio(rates, f"release {precision}")
    best = "ours bf16 weights" if "ours bf16 weights" in rates else f"ours {precision}"
    figures["infer_mode"] = best
    figures["infer_ratio"] = round(rates[best] / rates["baseline fp32"], 2)
    figures["infer_seq_per_s"] = round(rates[best], 1)
    print(f"infer: {best} / baseline fp32: x{figures['infer_ratio']:.2f}")
    if ns.loss_steps:
        n = ns.loss_steps
        losses = {"loss_fp32": loss_after(vecs, "fp32", n, 64, 1),
                  "loss_fp32_other_seed": loss_after(vecs, "fp32", n, 64, 2),
                  f"loss_{precision}": loss_after(vecs, precision, n, 64, 1)}
        print(f"loss after {n} steps at batch 64 (mean of the last 20, in fp32): "
              + ", ".join(f"{k[5:]} {v:.4f}" for k, v in losses.items())
              + f"; seed-to-seed noise {abs(losses['loss_fp32'] - losses['loss_fp32_other_seed']):.4f},"
              f" {precision} - fp32 {losses[f'loss_{precision}'] - losses['loss_fp32']:+.4f}")
        figures.update({k: round(v, 4) for k, v in losses.items()}, loss_steps=n)
    print(json.dumps(figures))


def _ratio(rates: dict[str, float], name: str) -> float:
    return round(rates[name] / rates["baseline fp32"], 2)


def _print(what: str, batch: int, rates: dict[str, float], precision: str) -> float:
    """Print one line of rates; return ours (in ``precision``) over the fp32 baseline."""
    ratio = _ratio(rates, f"ours {precision}")
    line = ", ".join(f"{name} {r:7.1f} seq/s" for name, r in rates.items())
    print(f"{what} batch {batch:4d}: {line}  (ours {precision} / baseline fp32: x{ratio:.2f}, "
          f"release {precision} / baseline fp32: x{_ratio(rates, f'release {precision}'):.2f})",
          flush=True)
    return ratio


if __name__ == "__main__":
    main()
