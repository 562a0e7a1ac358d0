"""What the machine is, read from a /proc/cpuinfo of our making: the CPU's name, its flags,
its bf16 units, and what each reader falls back to where the file says nothing."""

from __future__ import annotations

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
                      "heap_allocator_tuned"}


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
