"""``trainer.precision: auto``: bf16 where the hardware runs it natively and faster, else fp32.

- CUDA: ``bf16-mixed`` where the GPU supports bf16 (Ampere and newer), else ``32-true``.
- CPU: ``bf16-mixed`` where the CPU has bf16 matrix units (AMX or AVX512-BF16) AND a short
  probe (a training-sized linear layer, forward + backward, ~0.1 s) runs at least 2x faster
  under bf16 autocast than in fp32 (a whole step gains about half of that: on a 2-core Xeon
  with AMX the probe gives ~4x and a training step 1.6x); else ``32-true``. Without native units bf16 matmuls are emulated and
  several times slower; with AVX512-BF16 alone the gain depends on the chip, hence the probe.

Any other value (``32-true``, ``bf16-mixed``, ...) is Lightning's and is passed through.
Each resolution logs one line that says what was chosen and why.

``DEEPCAD_BF16`` (environment) overrides what ``auto`` finds on a CPU, so that one machine can
run the path that another would take: ``force`` resolves ``auto`` as a CPU with fast bf16
units does (``bf16-mixed``; torch emulates bf16 where the CPU lacks the units, slowly but
with bf16's rounding), ``off`` as a CPU without them (``32-true``); unset or ``auto``: the
probe. A job that keeps fp32 (``allow_bf16=False``) keeps it either way, as it does on every
machine. ``DEEPCAD_BF16=force make test`` and ``DEEPCAD_BF16=off make test`` are the test
runs of both kinds of CPU.
"""

from __future__ import annotations

import functools
import logging
import os
import time

import torch
from omegaconf import DictConfig, open_dict

from deepcad_lit.machine import cpu_bf16_units

log = logging.getLogger(__name__)

AUTO = "auto"
OVERRIDE_ENV = "DEEPCAD_BF16"
OVERRIDES = ("auto", "force", "off")


def cpu_override() -> str:
    """``DEEPCAD_BF16``: "auto" (unset), "force" or "off" (module doc); anything else is
    refused with the values it takes."""
    value = os.environ.get(OVERRIDE_ENV, "auto").strip().lower() or "auto"
    if value not in OVERRIDES:
        raise ValueError(f"{OVERRIDE_ENV}={value!r}: expected one of {', '.join(OVERRIDES)}")
    return value


@functools.lru_cache(maxsize=1)
def bf16_speedup(rows: int = 2048, width: int = 256, reps: int = 3) -> float:
    """fp32 time / bf16-autocast time of a linear layer's forward + backward (best of reps)."""
    torch.manual_seed(0)
    layer = torch.nn.Linear(width, 2 * width)
    x = torch.randn(rows, width, requires_grad=True)

    def step(bf16: bool) -> float:
        best = float("inf")
        for _ in range(reps + 1):                       # the first run warms the kernels
            t0 = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                y = layer(x)
            y.float().sum().backward()
            best = min(best, time.perf_counter() - t0)
        return best

    return step(False) / step(True)


def resolve(precision: str, accelerator: str = "cpu", allow_bf16: bool = True
            ) -> tuple[str, str]:
    """(Lightning precision, why) for ``precision`` on ``accelerator``."""
    if str(precision) != AUTO:
        return str(precision), "as configured"
    if not allow_bf16:
        return "32-true", "auto: this job trains in fp32"
    cuda = accelerator in ("gpu", "cuda") or (accelerator == AUTO and torch.cuda.is_available())
    if cuda:
        if torch.cuda.is_available() and torch.cuda.is_bf16_supported():
            return "bf16-mixed", "auto: the GPU supports bf16"
        return "32-true", "auto: no bf16 on this GPU"
    override = cpu_override()
    if override == "force":
        units = cpu_bf16_units()
        how = f"the CPU has {units}" if units else "emulated: the CPU has no bf16 units"
        return "bf16-mixed", f"auto: {OVERRIDE_ENV}=force ({how})"
    if override == "off":
        return "32-true", f"auto: {OVERRIDE_ENV}=off"
    units = cpu_bf16_units()
    if units is None:
        return "32-true", "auto: no native bf16 units on this CPU (AMX / AVX512-BF16)"
    speedup = bf16_speedup()
    if speedup < 2.0:     # a whole training step gains about half the matmuls' factor
        return "32-true", (f"auto: the CPU has {units}, but a bf16 probe ran only "
                           f"x{speedup:.2f} the fp32 speed")
    return "bf16-mixed", f"auto: the CPU has {units}; a bf16 probe ran x{speedup:.1f} fp32"


def apply(trainer_cfg: DictConfig, allow_bf16: bool = True) -> str:
    """Resolve ``trainer_cfg.precision`` in place (``auto`` -> a Lightning value), log the
    choice, and return it."""
    precision, why = resolve(trainer_cfg.get("precision", AUTO),
                             str(trainer_cfg.get("accelerator", "cpu")), allow_bf16)
    with open_dict(trainer_cfg):
        trainer_cfg.precision = precision
    log.info("precision: %s (%s)", precision, why)
    return precision


def inference_copy(net: torch.nn.Module, precision: str) -> torch.nn.Module:
    """The network for bulk inference in ``precision``: for ``bf16*`` a bf16 copy of its
    weights in eval mode (no autocast casts per operation: ~1.25x faster than autocast on a
    CPU with AMX; predictions agree with fp32's except at near-ties of the logits), else the
    network itself in eval mode. Scored tables use fp32 (one checkpoint, one figure)."""
    import copy
    if str(precision).startswith("bf16"):
        return copy.deepcopy(net).to(torch.bfloat16).eval()
    return net.eval()
