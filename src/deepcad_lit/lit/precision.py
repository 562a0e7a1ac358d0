"""``trainer.precision: auto``: bf16 where the hardware runs it natively and faster, else fp32.

- CUDA: ``bf16-mixed`` where the GPU supports bf16 (Ampere and newer), else ``32-true``.
- CPU: ``bf16-mixed`` where the CPU has bf16 matrix units (AMX or AVX512-BF16) AND a short
  probe (a training-sized linear layer, forward + backward, ~0.1 s) runs at least 2x faster
  under bf16 autocast than in fp32 (a whole step gains about half of that: on a 2-core Xeon
  with AMX the probe gives ~4x and a training step 1.6x); else ``32-true``. Without native units bf16 matmuls are emulated and
  several times slower; with AVX512-BF16 alone the gain depends on the chip, hence the probe.

Any other value (``32-true``, ``bf16-mixed``, ...) is Lightning's and is passed through.
Each resolution logs one line that says what was chosen and why.
"""

from __future__ import annotations

import functools
import logging
import time

import torch
from omegaconf import DictConfig, open_dict

from deepcad_lit.machine import cpu_bf16_units

log = logging.getLogger(__name__)

AUTO = "auto"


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
