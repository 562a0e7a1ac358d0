"""What the machine is: the CPU's name, its flags, its native bf16 matrix units, which of its
cores are free, and the versions a report names. The one reader of /proc/cpuinfo and
/proc/stat for the package, its tasks and its benchmarks.

Standard library only at import (``cad/`` and the benchmarks may import it without torch);
:func:`describe` and :func:`choose_threads` import torch when called.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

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


# --- the cores that are free ---------------------------------------------------------------

#: Linux's per-core time counters (absent elsewhere: torch's threads are then left as they are).
STAT = Path("/proc/stat")
#: a core busy for at least this share of the sampled window is another process's
BUSY_SHARE = 0.5
#: the window over which the cores' busy time is sampled at start, seconds
SAMPLE_SECONDS = 0.4
#: the cores this process had before :func:`choose_threads` pinned it (a comma list): its
#: worker processes go back to them (:func:`unpin`) and count them (:func:`usable_cores`)
CPUS_ENV = "DEEPCAD_LIT_CPUS"


@dataclass(frozen=True)
class ThreadChoice:
    """What :func:`choose_threads` found and did.

    ``threads``: torch's intra-op threads it set (None: left as torch had them); ``cpus``: the
    cores it pinned the process's threads to (None: not pinned); ``busy``: each sampled core's
    busy share of the window (empty: not sampled); ``line``: the log line that says so.
    """

    threads: int | None
    cpus: tuple[int, ...] | None
    busy: Mapping[int, float] = field(default_factory=dict)
    line: str = ""


_thread_choice: ThreadChoice | None = None
_thread_setting: int | str | None = None      # the setting that made it
_unpin_at_fork = False


def read_stat() -> str:
    """The text of /proc/stat ("" where there is none)."""
    try:
        return STAT.read_text(encoding="ascii", errors="replace")
    except OSError:
        return ""


def parse_stat(text: str) -> dict[int, tuple[int, int]]:
    """Each core's (busy, total) time in clock ticks, from the ``cpuN`` lines of /proc/stat
    (the summed ``cpu`` line is left out). Idle is ``idle + iowait``; busy is the rest of
    ``user nice system idle iowait irq softirq steal`` (guest time is inside user already;
    steal is time the hypervisor gave another machine, so busy). A ``cpuN`` line that is not
    numbers is a ValueError naming it."""
    out: dict[int, tuple[int, int]] = {}
    for line in text.splitlines():
        name, _, rest = line.partition(" ")
        if not name.startswith("cpu") or name == "cpu":
            continue
        try:
            index = int(name[3:])
            ticks = [int(v) for v in rest.split()[:8]]
        except ValueError:
            raise ValueError(f"{STAT}: not a core's times: {line[:80]!r}") from None
        if len(ticks) < 4:
            raise ValueError(f"{STAT}: fewer than 4 times for {name}: {line[:80]!r}")
        total = sum(ticks)
        idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)
        out[index] = (total - idle, total)
    return out


def core_busy(seconds: float = SAMPLE_SECONDS, read: Callable[[], str] = read_stat,
              sleep: Callable[[float], None] = time.sleep) -> dict[int, float]:
    """Each core's busy share (0..1) over ``seconds``: two readings of /proc/stat
    (:func:`parse_stat`) that far apart. Cores in only one reading are left out; a core
    with no ticks in between counts as idle. Empty where there is no /proc/stat."""
    before = parse_stat(read())
    if not before:
        return {}
    sleep(seconds)
    after = parse_stat(read())
    shares: dict[int, float] = {}
    for core in sorted(before.keys() & after.keys()):
        busy = after[core][0] - before[core][0]
        total = after[core][1] - before[core][1]
        shares[core] = min(1.0, max(0.0, busy / total)) if total > 0 else 0.0
    return shares


def _cores(cpus: Iterable[int]) -> str:
    return ", ".join(f"cpu{c}" for c in cpus)


def decide_threads(allowed: Iterable[int], busy: Mapping[int, float], torch_threads: int,
                   threshold: float = BUSY_SHARE) -> ThreadChoice:
    """The threads to train on, from the cores this process may use (``allowed``), each one's
    busy share (:func:`core_busy`) and torch's own thread count; nothing is applied here.

    Why: torch splits each operation evenly between its threads and waits for the last one.
    A thread on a core that another process keeps busy gets half of it, so every other
    thread waits for it: on 2 cores with one busy, 2 threads made 0.34x the steps of a quiet
    machine where losing the core alone would explain 0.5x.

    - no core busy (at least ``threshold`` of the window): torch's threads, not pinned (what
      a quiet machine always had);
    - some busy, some free: one thread per free core (at most torch's count), the process
      pinned to the free cores;
    - every core busy: 1 thread, not pinned (no core is better than another; one thread
      waits for nobody).
    Cores with no sample count as free.
    """
    cores = sorted(set(allowed))
    if not cores:
        raise ValueError("no cores to choose from")
    taken = [c for c in cores if busy.get(c, 0.0) >= threshold]
    free = [c for c in cores if c not in taken]
    head = f"{len(cores)} core{'s' if len(cores) != 1 else ''}, " + (
        "none busy" if not taken else
        f"{len(taken)} busy ({', '.join(f'cpu{c} {100 * busy[c]:.0f}%' for c in taken)})")
    if not taken:
        return ThreadChoice(None, None, dict(busy),
                            f"{head}: training on torch's {torch_threads} "
                            f"thread{'s' if torch_threads != 1 else ''}")
    if not free:
        return ThreadChoice(1, None, dict(busy),
                            f"{head}: training on 1 thread, not pinned (no core is free)")
    n = max(1, min(len(free), int(torch_threads)))
    return ThreadChoice(n, tuple(free), dict(busy),
                        f"{head}: training on {n} thread{'s' if n != 1 else ''}, {_cores(free)}")


def _setting(threads: Any) -> int | str:
    """``threads`` of a config: an int >= 1, "auto" (None too) or "torch"."""
    if threads is None or (isinstance(threads, str) and threads.strip().lower() == "auto"):
        return "auto"
    if isinstance(threads, str) and threads.strip().lower() == "torch":
        return "torch"
    try:
        n = int(threads)
    except (TypeError, ValueError):
        n = 0
    if isinstance(threads, bool) or n < 1 or str(n) != str(threads).strip():
        raise ValueError(f"threads={threads!r}: give a number of threads >= 1, auto (the "
                         "free cores at start) or torch (torch's own threads)")
    return n


def choose_threads(threads: Any = None, *, seconds: float = SAMPLE_SECONDS,
                   read: Callable[[], str] = read_stat,
                   sleep: Callable[[float], None] = time.sleep) -> ThreadChoice:
    """Set torch's threads for this process, and log one line saying what and why.

    ``threads``: a number (that many, not pinned: the command's choice wins), ``torch``
    (torch's own), or ``auto`` / None: the cores that are free now
    (:func:`core_busy` over ``seconds``, :func:`decide_threads`; a core busy in that window
    is sampled again, and is busy only if it is in both), the process pinned to them
    (``os.sched_setaffinity``) so that its threads do not land on a busy core. With
    ``OMP_NUM_THREADS`` in the environment, ``auto`` leaves torch's threads as torch set them
    from it. The first call decides: a later one with ``auto`` or the same setting returns its
    choice (the main job's stages ask again), another number applies.

    Pinning sets every thread the process has now, and so every thread it starts later; the
    processes it starts are given their cores back (:func:`unpin`: forked ones at once,
    others when they call it), since a worker that takes one task at a time still adds what
    it gets of a busy core, where a torch thread there holds up the others.
    """
    global _thread_choice, _thread_setting
    import torch
    setting = _setting(threads)
    if _thread_choice is not None and setting in ("auto", _thread_setting):
        return _thread_choice
    _thread_setting = setting
    if isinstance(setting, int):
        kept = not set_threads(setting)
        choice = ThreadChoice(setting, None, {}, f"threads={setting}: training on {setting} "
                              f"thread{'s' if setting != 1 else ''}, as the command says "
                              "(the cores not sampled" + ("; torch's own count, so torch is "
                              "not told it again" if kept else "") + ")")
        _thread_choice = choice
    elif setting == "torch" or os.environ.get("OMP_NUM_THREADS", "").strip():
        why = ("threads=torch" if setting == "torch"
               else f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS'].strip()}")
        n = torch.get_num_threads()
        choice = ThreadChoice(None, None, {}, f"{why}: training on torch's {n} "
                              f"thread{'s' if n != 1 else ''} (the cores not sampled)")
        _thread_choice = choice
    else:
        try:
            allowed = sorted(os.sched_getaffinity(0))
            busy = core_busy(seconds, read, sleep)
            if any(v >= BUSY_SHARE for v in busy.values()):
                # a second look: a core busy for a moment (a process starting) is not taken
                again = core_busy(seconds, read, sleep)
                busy = {c: min(v, again.get(c, v)) for c, v in busy.items()}
        except (AttributeError, OSError, ValueError) as e:     # not Linux, or no /proc/stat
            allowed, busy, reason = [], {}, str(e)
        else:
            reason = "no per-core times in /proc/stat"
        n = torch.get_num_threads()
        if not busy or not allowed:
            choice = ThreadChoice(None, None, {}, f"the cores not sampled ({reason}): "
                                  f"training on torch's {n} thread{'s' if n != 1 else ''}")
        else:
            choice = decide_threads(allowed, busy, n)
            if choice.threads is not None:
                set_threads(choice.threads)
            if choice.cpus is not None:
                _pin(choice.cpus, allowed)
        _thread_choice = choice
    log.info("threads: %s", choice.line)
    return choice


def set_threads(n: int) -> bool:
    """Torch's intra-op threads to ``n``; True if it had to be told, False where ``n`` was
    already its count (then nothing is called).

    ``torch.set_num_threads`` is not free where it changes nothing: after it, a training step of
    the main job's recipe took 24% longer at the same 2 threads (AMD EPYC, 2 cores, torch
    2.13 with MKL and GNU OpenMP: 134 / 118 against 107 / 95 ms in two rounds of fresh
    processes; ``benchmarks/thread_setting.py``), and turning MKL's dynamic threading back on
    after it recovered only ~4%. So an explicit ``threads=N`` that is torch's own count, as
    ``threads=2`` is on a 2-core machine, leaves torch as it is.
    """
    import torch
    if n == torch.get_num_threads():
        return False
    torch.set_num_threads(n)
    return True


def _pin(cpus: Iterable[int], allowed: Iterable[int]) -> None:
    """Every thread of this process onto ``cpus``; the cores it had (``allowed``) recorded in
    :data:`CPUS_ENV` for its worker processes, and forked children given them back."""
    global _unpin_at_fork
    os.environ[CPUS_ENV] = ",".join(str(c) for c in sorted(allowed))
    cpus = set(cpus)
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:                  # a thread that ended meanwhile
            pass
    if not _unpin_at_fork:
        os.register_at_fork(after_in_child=unpin)
        _unpin_at_fork = True


def _env_cpus() -> set[int] | None:
    text = os.environ.get(CPUS_ENV, "").strip()
    if not text:
        return None
    try:
        cpus = {int(c) for c in text.split(",")}
    except ValueError:
        return None
    return cpus or None


def unpin() -> None:
    """In a worker process: back onto every core its parent had before :func:`choose_threads`
    pinned it (:data:`CPUS_ENV`); a no-op where the parent pinned nothing. Worker processes
    take one task at a time, so one on a busy core still adds what it gets of it."""
    cpus = _env_cpus()
    if cpus is None:
        return
    try:
        os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError):
        pass


def usable_cores() -> int:
    """The cores worker pools may use: those this process had before it pinned its torch
    threads (:func:`choose_threads`), else those it may use now."""
    cpus = _env_cpus()
    if cpus is not None:
        return len(cpus)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:               # not on Linux
        return max(1, os.cpu_count() or 1)


def pinned_cpus() -> list[int] | None:
    """The cores :func:`choose_threads` pinned this process to, or None."""
    choice = _thread_choice
    return list(choice.cpus) if choice is not None and choice.cpus is not None else None


def describe() -> dict[str, Any]:
    """What ran it: the CPU's name, cores, native bf16/AMX, Python and torch versions, torch's
    threads (and the line of :func:`choose_threads` where it chose them, the cores it pinned),
    whether torch sees a GPU."""
    import torch
    flags = cpu_flags()
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "amx": "amx_bf16" in flags,
            "avx512_bf16": "avx512_bf16" in flags, "python": platform.python_version(),
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "thread_choice": _thread_choice.line if _thread_choice is not None else None,
            "pinned_cpus": pinned_cpus(), "cuda": torch.cuda.is_available(),
            "heap_allocator_tuned": bool(_allocator_tuned)}
