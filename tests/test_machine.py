"""What the machine is, read from a /proc/cpuinfo and /proc/stat of our making: the CPU's name,
its flags, its bf16 units, which cores are busy and the threads chosen from them, and what each
reader falls back to where the file says nothing."""

from __future__ import annotations

import logging
import os
import platform

import pytest

from deepcad_lit import machine

# two CPUs as Linux lists them (abridged): the first one's fields count
CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_bf16 amx_tile

processor\t: 1
vendor_id\t: GenuineIntel
model name\t: some other name
flags\t\t: fpu sse2
"""


@pytest.fixture
def cpuinfo(tmp_path, monkeypatch):
    """Point the module at a cpuinfo file written by the test; returns its writer."""
    path = tmp_path / "cpuinfo"
    monkeypatch.setattr(machine, "CPUINFO", path)
    return path.write_text


def test_name_flags_and_units_of_the_first_cpu(cpuinfo):
    cpuinfo(CPUINFO)
    assert machine.cpu_name() == "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz"
    assert machine.cpu_flags() == {"fpu", "sse2", "avx2", "avx512f", "avx512_bf16", "amx_bf16",
                                   "amx_tile"}
    assert machine.cpu_bf16_units() == "AMX"          # AMX before AVX512-BF16 where both are there


def test_units_by_flag(cpuinfo):
    cpuinfo("model name\t: x\nflags\t\t: avx2 avx512_bf16\n")
    assert machine.cpu_bf16_units() == "AVX512-BF16"
    cpuinfo("model name\t: x\nflags\t\t: avx2 avx512f\n")
    assert machine.cpu_bf16_units() is None
    # a flag's name inside another word is not the flag
    cpuinfo("model name\t: x\nflags\t\t: noamx_bf16x\n")
    assert machine.cpu_bf16_units() is None


def test_without_cpuinfo_the_readers_fall_back(cpuinfo, monkeypatch):
    # no file at all (not Linux): the name from platform, no flags, no units
    assert machine.cpu_name() == (platform.processor() or platform.machine() or "unknown")
    assert machine.cpu_flags() == frozenset() and machine.cpu_bf16_units() is None
    # a file without the fields (an ARM Linux has no "model name")
    cpuinfo("processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd\n")
    monkeypatch.setattr(platform, "processor", lambda: "")
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    assert machine.cpu_name() == "aarch64"
    assert machine.cpu_flags() == frozenset()


def test_describe_names_the_cpu_and_its_units(cpuinfo):
    import torch
    cpuinfo(CPUINFO)
    d = machine.describe()
    assert d["cpu"] == "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz"
    assert d["amx"] is True and d["avx512_bf16"] is True
    assert d["torch"] == torch.__version__ and d["python"] == platform.python_version()
    assert set(d) == {"cpu", "cores", "amx", "avx512_bf16", "python", "torch", "threads", "cuda",
                      "heap_allocator_tuned", "thread_choice", "pinned_cpus"}


def test_every_reader_of_the_machine_is_this_module():
    """The main job's report, auto precision and the benchmarks ask this module."""
    from deepcad_lit.lit import precision
    from deepcad_lit.tasks import main
    assert main.machine is machine.describe
    assert precision.cpu_bf16_units is machine.cpu_bf16_units


def test_keep_freed_memory_applies_once_and_can_be_turned_off():
    """glibc's allocator keeps large freed blocks (the package's CLI sets it); the environment
    variable leaves glibc's default. Each case in a fresh process (mallopt is per process)."""
    import platform
    import subprocess
    import sys

    code = ("from deepcad_lit.machine import keep_freed_memory as k, describe; "
            "a = k(); print(a, k(), describe()['heap_allocator_tuned'])")
    glibc = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    on = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                        check=True, env={**os.environ, "DEEPCAD_MALLOC": ""}).stdout.split()
    assert on == [str(glibc)] * 3
    off = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "DEEPCAD_MALLOC": "default"}
                         ).stdout.split()
    assert off == ["False"] * 3


# --- the cores that are free -----------------------------------------------------------------

def stat(*cores: tuple[int, int, int]) -> str:
    """A /proc/stat of cores given as (user, system, idle) ticks (iowait 5, the rest 0)."""
    total = [sum(c[i] for c in cores) for i in range(3)]
    lines = [f"cpu  {total[0]} 0 {total[1]} {total[2]} 0 0 0 0 0 0"]
    lines += [f"cpu{i} {u} 0 {s} {idle} 5 0 0 0 0 0" for i, (u, s, idle) in enumerate(cores)]
    return "\n".join(lines + ["intr 123 0 0", "ctxt 456", "processes 7"]) + "\n"


def readings(*texts: str):
    """A reader that returns ``texts`` one after another, and a sleep that records its wait."""
    it = iter(texts)
    waited: list[float] = []
    return (lambda: next(it)), waited.append, waited


def test_parse_stat_reads_each_core_and_skips_the_sum():
    text = stat((100, 20, 500), (7, 3, 90))
    # busy = user + nice + system + irq + softirq + steal; idle = idle + iowait
    assert machine.parse_stat(text) == {0: (120, 625), 1: (10, 105)}
    assert machine.parse_stat("") == {}
    steal = "cpu0 10 0 0 80 0 0 0 10 4 0\n"            # steal is busy; guest is inside user
    assert machine.parse_stat(steal) == {0: (20, 100)}
    with pytest.raises(ValueError, match=r"/proc/stat.*cpu1 x"):
        machine.parse_stat("cpu0 1 2 3 4\ncpu1 x 2 3 4\n")
    with pytest.raises(ValueError, match="fewer than 4"):
        machine.parse_stat("cpu0 1 2\n")


def test_core_busy_is_the_share_of_the_window_each_core_worked():
    # over the window cpu0 did 3 of 100 ticks, cpu1 97 of 100, cpu2 nothing at all
    read, sleep, waited = readings(stat((100, 0, 500), (50, 50, 100), (1, 1, 1)),
                                   stat((102, 1, 597), (140, 57, 103), (1, 1, 1)))
    busy = machine.core_busy(0.3, read, sleep)
    assert waited == [0.3]
    assert busy == pytest.approx({0: 0.03, 1: 0.97, 2: 0.0})
    # no /proc/stat: nothing sampled, no wait
    read, sleep, waited = readings("")
    assert machine.core_busy(0.3, read, sleep) == {} and waited == []


def test_decide_threads_leaves_a_quiet_machine_alone():
    choice = machine.decide_threads([0, 1], {0: 0.03, 1: 0.10}, torch_threads=2)
    assert choice.threads is None and choice.cpus is None
    assert choice.line == "2 cores, none busy: training on torch's 2 threads"


def test_decide_threads_trains_on_the_free_cores_only():
    choice = machine.decide_threads([0, 1], {0: 0.02, 1: 0.97}, torch_threads=2)
    assert (choice.threads, choice.cpus) == (1, (0,))
    assert choice.line == "2 cores, 1 busy (cpu1 97%): training on 1 thread, cpu0"
    # four cores, the first busy: three threads on the other three
    choice = machine.decide_threads([0, 1, 2, 3], {0: 0.6, 1: 0.1, 2: 0.49, 3: 0.0}, 4)
    assert (choice.threads, choice.cpus) == (3, (1, 2, 3))
    assert choice.line.startswith("4 cores, 1 busy (cpu0 60%): training on 3 threads")
    # never more threads than torch would use (8 logical cores, torch's 4), pinned to all free
    choice = machine.decide_threads(range(8), {7: 1.0}, torch_threads=4)
    assert (choice.threads, choice.cpus) == (4, (0, 1, 2, 3, 4, 5, 6))
    # only the cores this process may use count (a busy core outside them is not its business)
    choice = machine.decide_threads([0, 1], {0: 0.0, 1: 0.0, 2: 1.0}, torch_threads=2)
    assert choice.cpus is None and choice.threads is None


def test_decide_threads_on_a_machine_busy_everywhere_takes_one_thread_unpinned():
    choice = machine.decide_threads([0, 1], {0: 0.9, 1: 0.8}, torch_threads=2)
    assert (choice.threads, choice.cpus) == (1, None)
    assert "2 busy (cpu0 90%, cpu1 80%)" in choice.line and "not pinned" in choice.line


def _no_sampling():
    raise AssertionError("the cores were sampled")


def test_an_explicit_setting_wins_over_the_sample(monkeypatch, caplog):
    import logging

    import torch
    before = torch.get_num_threads()
    monkeypatch.setattr(machine, "_thread_choice", None)
    try:
        with caplog.at_level(logging.INFO, logger="deepcad_lit.machine"):
            choice = machine.choose_threads(1, read=_no_sampling)
        assert (choice.threads, choice.cpus) == (1, None) and torch.get_num_threads() == 1
        assert "threads=1: training on 1 thread, as the command says" in caplog.text
        # asked again with the same setting (the main job's stages): the same choice, one line
        assert machine.choose_threads(1, read=_no_sampling) is choice
        assert caplog.text.count("as the command says") == 1
        monkeypatch.setattr(machine, "_thread_choice", None)
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        choice = machine.choose_threads("auto", read=_no_sampling)
        assert choice.threads is None and choice.line.startswith("OMP_NUM_THREADS=1: ")
        monkeypatch.setattr(machine, "_thread_choice", None)
        monkeypatch.delenv("OMP_NUM_THREADS")
        choice = machine.choose_threads("torch", read=_no_sampling)
        assert choice.threads is None and choice.line.startswith("threads=torch: ")
    finally:
        torch.set_num_threads(before)
    for bad in ("two", 0, -1, 1.5, True):
        with pytest.raises(ValueError, match="threads="):
            machine.choose_threads(bad, read=_no_sampling)


def test_torch_is_not_told_a_thread_count_it_already_has(monkeypatch, caplog):
    """threads=N where N is torch's own count calls nothing (torch.set_num_threads slows a
    step at an unchanged count: machine.set_threads); another N is set."""
    import torch
    calls = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    monkeypatch.setattr(machine, "_thread_choice", None)
    own = torch.get_num_threads()
    with caplog.at_level(logging.INFO, logger="deepcad_lit.machine"):
        choice = machine.choose_threads(own, read=_no_sampling)
    assert choice.threads == own and calls == []
    assert "torch's own count, so torch is not told it again" in caplog.text
    monkeypatch.setattr(machine, "_thread_choice", None)
    machine.choose_threads(own + 1, read=_no_sampling)
    assert calls == [own + 1]
    assert machine.set_threads(own) is False and machine.set_threads(own + 2) is True
    assert calls == [own + 1, own + 2]


def test_a_core_busy_for_a_moment_is_not_taken(monkeypatch):
    """A core busy in the first window and idle in the second (a process starting): free."""
    import torch
    monkeypatch.setattr(machine, "_thread_choice", None)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
    before = [(0, 0, 1000)] * (cores[-1] + 1)
    busy = [(0, 0, 1100)] * cores[-1] + [(90, 0, 1010)]
    idle = [(0, 0, 1200)] * cores[-1] + [(92, 0, 1108)]
    read, sleep, waited = readings(stat(*before), stat(*busy), stat(*busy), stat(*idle))
    n = torch.get_num_threads()
    choice = machine.choose_threads("auto", read=read, sleep=sleep)
    assert waited == [machine.SAMPLE_SECONDS] * 2             # it looked twice
    assert choice.threads is None and choice.cpus is None and torch.get_num_threads() == n
    assert choice.busy[cores[-1]] == pytest.approx(0.02)       # the lower of the two shares


def test_without_proc_stat_torch_keeps_its_threads(monkeypatch):
    import torch
    monkeypatch.setattr(machine, "_thread_choice", None)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    n = torch.get_num_threads()
    choice = machine.choose_threads(None, read=lambda: "")
    assert choice.threads is None and choice.cpus is None and torch.get_num_threads() == n
    assert "not sampled" in choice.line


# Run in a fresh process: it pins that process. The last core this machine lets us use is
# reported 97% busy by a fake /proc/stat; the others idle.
PIN_CHILD = r"""
import json, multiprocessing as mp, os, sys, threading
import torch
from deepcad_lit import machine
from deepcad_lit.cad.workers import default_workers

def stat(busy, ticks):
    lines = []
    for c in sorted(os.sched_getaffinity(0) | set(PINNED_FROM)):
        lines.append(f"cpu{c} {busy.get(c, 0)} 0 0 {ticks - busy.get(c, 0)} 0 0 0 0 0 0")
    return "\n".join(lines) + "\n"

def affinity(q):
    q.put(sorted(os.sched_getaffinity(0)))

def unpinned(q):
    machine.unpin()
    q.put(sorted(os.sched_getaffinity(0)))

if __name__ == "__main__":
    PINNED_FROM = allowed = sorted(os.sched_getaffinity(0))
    texts = iter([stat({}, 1000), stat({allowed[-1]: 98}, 1100),
                  stat({allowed[-1]: 98}, 1100), stat({allowed[-1]: 195}, 1200)])
    early = threading.Thread(target=threading.Event().wait, args=(30,), daemon=True)
    early.start()                    # a thread that exists before the choice: pinned too
    choice = machine.choose_threads("auto", read=lambda: next(texts), sleep=lambda s: None)
    again = machine.choose_threads(None, read=lambda: 1 / 0)     # once per process
    out = {"line": choice.line, "threads": torch.get_num_threads(),
           "same": again is choice,
           "main": sorted(os.sched_getaffinity(0)),
           "early": sorted(os.sched_getaffinity(early.native_id)),
           "env": os.environ.get(machine.CPUS_ENV), "usable": machine.usable_cores(),
           "workers": default_workers(), "describe": machine.describe()["pinned_cpus"]}
    for method, target in (("fork", affinity), ("spawn", affinity), ("spawn", unpinned),
                           ("forkserver", unpinned)):
        ctx = mp.get_context(method)
        q = ctx.Queue()
        p = ctx.Process(target=target, args=(q,))
        p.start()
        out[f"{method} {target.__name__}"] = q.get(timeout=60)
        p.join()
    print(json.dumps(out))
"""


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs Linux and at least two usable cores")
def test_a_busy_core_pins_the_training_to_the_others_and_its_workers_get_every_core(tmp_path):
    import json
    import subprocess
    import sys

    allowed = sorted(os.sched_getaffinity(0))
    script = tmp_path / "pin_child.py"
    script.write_text(PIN_CHILD)
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", machine.CPUS_ENV)}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          env=env, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    free = allowed[:-1]
    assert out["line"] == (f"{len(allowed)} cores, 1 busy (cpu{allowed[-1]} 97%): training on "
                           f"{min(len(free), out['threads'])} thread"
                           f"{'s' if len(free) > 1 else ''}, "
                           + ", ".join(f"cpu{c}" for c in free))
    assert 1 <= out["threads"] <= len(free) and out["same"]
    assert out["main"] == free and out["early"] == free and out["describe"] == free
    # the worker pools count and get every core the process had
    assert out["env"] == ",".join(map(str, allowed))
    assert out["usable"] == len(allowed) and out["workers"] == len(allowed)
    assert out["fork affinity"] == allowed            # forked: given back at once
    assert out["spawn affinity"] == free              # spawned: inherits the pin ...
    assert out["spawn unpinned"] == allowed           # ... until it calls unpin (the pools do)
    assert out["forkserver unpinned"] == allowed


@pytest.mark.parametrize("task", ["main", "train", "train_lgan", "train_pc2cad",
                                  "equal_budget"])
def test_every_training_task_chooses_its_threads_by_default(task, monkeypatch, tmp_path):
    """``threads`` is the root config's ``auto`` for each training task (a task that set it to
    null would train on torch's threads again), and each task's run asks
    :func:`machine.choose_threads` with it before it trains."""
    import importlib
    from pathlib import Path

    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    conf = Path(__file__).resolve().parents[1] / "conf"
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=[f"task={task}"])
        assert compose("config", overrides=[f"task={task}", "threads=torch"]).threads == "torch"
    GlobalHydra.instance().clear()
    assert cfg.threads == "auto"

    class Chosen(Exception):
        pass

    def fake_choose(threads):
        raise Chosen(threads)

    module = importlib.import_module(f"deepcad_lit.tasks.{task}")
    monkeypatch.setattr(module, "choose_threads", fake_choose)
    from omegaconf import open_dict
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path / "run")
        cfg.ae_ckpt = "unused.ckpt"
    with pytest.raises(Chosen, match="auto"):
        module.run(cfg)


def test_the_worker_pools_give_their_workers_every_core():
    from deepcad_lit.data.procedural import dataset
    pool = dataset._pool(1)
    try:
        assert pool._initializer is machine.unpin
    finally:
        pool.shutdown()
