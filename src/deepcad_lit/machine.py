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


# glibc's mallopt parameters (malloc.h) and the allocator setting of this package
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
HEAP_THRESHOLD = 1 << 30             # blocks up to 1 GiB from the heap, kept when freed
MALLOC_ENV = "DEEPCAD_MALLOC"        # "default": leave glibc's allocator as it is
_allocator_tuned: bool | None = None


def keep_freed_memory(threshold: int = HEAP_THRESHOLD) -> bool:
    """Make glibc's malloc serve blocks up to ``threshold`` bytes from its heap and keep
    what is freed (no ``munmap`` / trim below ``2 x threshold``); True where it applied.

    Why: glibc gives every block above its mmap threshold (128 KiB, at most 32 MiB after its
    own adjustment) fresh pages from the kernel and returns them on free. A training step
    that allocates and frees the same large CPU tensors every step (PointNet++'s grouped
    features are ~100 MB a level at batch 128) then faults every page in again each step:
    on a 2-core AMD EPYC, 2.1 million page faults and 7.1 s of kernel time in a 13.3 s step
    at batch 128, one thread (``benchmarks/allocator.py``). With the blocks kept, the same
    step has none and takes 5.7 s.
    The cost: the process keeps its peak heap instead of returning it between steps.

    Linux with glibc only (False elsewhere, e.g. musl or macOS); ``DEEPCAD_MALLOC=default``
    in the environment turns it off. Applied once per process; later calls return the first
    answer.
    """
    global _allocator_tuned
    if _allocator_tuned is not None:
        return _allocator_tuned
    _allocator_tuned = False
    if os.environ.get(MALLOC_ENV, "").strip().lower() == "default" or \
            platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6")
        _allocator_tuned = bool(libc.mallopt(_M_MMAP_THRESHOLD, int(threshold))) and bool(
            libc.mallopt(_M_TRIM_THRESHOLD, 2 * int(threshold)))
    except (OSError, AttributeError):
        _allocator_tuned = False
    return _allocator_tuned


def describe() -> dict[str, Any]:
    """What ran it: the CPU's name, cores, native bf16/AMX, Python and torch versions, torch's
    threads, whether torch sees a GPU."""
    import torch
    flags = cpu_flags()
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "amx": "amx_bf16" in flags,
            "avx512_bf16": "avx512_bf16" in flags, "python": platform.python_version(),
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "cuda": torch.cuda.is_available(), "heap_allocator_tuned": bool(_allocator_tuned)}
