"""What the machine is: the CPU's name, its flags, its native bf16 matrix units, and the
versions a report names. The one reader of /proc/cpuinfo for the package, its tasks and its
benchmarks.

Standard library only at import (``cad/`` and the benchmarks may import it without torch);
:func:`describe` imports torch when called.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

#: Linux's description of the CPUs (absent elsewhere: every reader then falls back).
CPUINFO = Path("/proc/cpuinfo")


def _cpuinfo_lines() -> list[str]:
    try:
        return CPUINFO.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return []


def cpu_name() -> str:
    """The CPU's model name (the first ``model name`` of /proc/cpuinfo), else what
    :mod:`platform` says, else "unknown"."""
    for line in _cpuinfo_lines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine() or "unknown"


def cpu_flags() -> frozenset[str]:
    """The first CPU's feature flags (``flags`` of /proc/cpuinfo); empty where there are none."""
    for line in _cpuinfo_lines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def cpu_bf16_units() -> str | None:
    """The CPU's native bf16 matrix units ("AMX", "AVX512-BF16") or None (Linux flags)."""
    flags = cpu_flags()
    if "amx_bf16" in flags:
        return "AMX"
    if "avx512_bf16" in flags:
        return "AVX512-BF16"
    return None


def describe() -> dict[str, Any]:
    """What ran it: the CPU's name, cores, native bf16/AMX, Python and torch versions, torch's
    threads, whether torch sees a GPU."""
    import torch
    flags = cpu_flags()
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "amx": "amx_bf16" in flags,
            "avx512_bf16": "avx512_bf16" in flags, "python": platform.python_version(),
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "cuda": torch.cuda.is_available()}
