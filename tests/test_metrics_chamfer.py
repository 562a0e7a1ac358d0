"""Chamfer distance (functional and ChamferDistance), the summaries (over all models too:
ChamferOverAll, an invalid model as infinite), InvalidRatio: against
a plain numpy brute force written here, on both backends (torch and the numba kernel); the
kernel without a C compiler on PATH, from numba's disk cache, and from a read-only install.

Agreement is asserted as an *absolute* 1e-6 on clouds inside the [-1, 1] cube (the float32
expansion |a|^2 + |b|^2 - 2 a.b; see deepcad_lit.metrics.functional), which is the last digit
the tables print (CD x 10^3 to 3 decimals).
"""

from __future__ import annotations

import doctest
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
import torch

from deepcad_lit.metrics import ChamferDistance, ChamferOverAll, InvalidRatio
from deepcad_lit.metrics import _kernel
from deepcad_lit.metrics import chamfer as chamfer_module
from deepcad_lit.metrics import functional as F
from deepcad_lit.metrics import invalid as invalid_module

ATOL = 1e-6
BACKENDS = ["torch", pytest.param("numba", marks=pytest.mark.skipif(
    _kernel.load() is None, reason=f"numba kernel unavailable: {_kernel.unavailable_reason}"))]
KERNEL_SOURCE = Path(_kernel.__file__).with_name("_numba_chamfer.py")


def np_nearest(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brute force, float64: squared distance of each point of a to b, and of b to a."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    return d.min(axis=1), d.min(axis=0)


def np_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d_ab, d_ba = np_nearest(a, b)
    return float(d_ab.mean() + d_ba.mean())


def clouds(seed: int, n: int, points: int, offset: float = 0.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, points, 3, generator=g) * 2 - 1 + offset


def test_doctests():
    for module in (chamfer_module, invalid_module):
        assert doctest.testmod(module).failed == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_chamfer_distance_against_brute_force(backend, monkeypatch):
    a, b = clouds(0, 5, 301), clouds(1, 5, 170)          # N odd, M not a multiple of 8
    expected = [np_chamfer(x, y) for x, y in zip(a.numpy(), b.numpy())]
    got = F.chamfer_distance(a, b, backend=backend)
    assert got.shape == (5,) and got.dtype == torch.float32
    np.testing.assert_allclose(got.double().numpy(), expected, rtol=0, atol=ATOL)
    monkeypatch.setattr(F, "_KERNEL_PAIRS", 2)           # the kernel path's pair chunks
    got = F.chamfer_distance(a, b, backend=backend)
    np.testing.assert_allclose(got.double().numpy(), expected, rtol=0, atol=ATOL)


def test_nearest_squared_distances_against_brute_force():
    a, b = clouds(2, 3, 200), clouds(3, 3, 90)
    # A small block size exercises the row blocks and the running column minimum.
    d_ab, d_ba = F.nearest_squared_distances(a, b, block_entries=1000)
    for k in range(3):
        e_ab, e_ba = np_nearest(a[k].numpy(), b[k].numpy())
        np.testing.assert_allclose(d_ab[k].double().numpy(), e_ab, rtol=0, atol=ATOL)
        np.testing.assert_allclose(d_ba[k].double().numpy(), e_ba, rtol=0, atol=ATOL)


@pytest.mark.parametrize("backend", BACKENDS)
def test_pairwise_chamfer_against_brute_force(backend):
    A, B = clouds(4, 7, 150), clouds(5, 5, 110)
    expected = np.array([[np_chamfer(x, y) for y in B.numpy()] for x in A.numpy()])
    for chunk, block_entries in [(64, None), (3, 5000), (2, 1000)]:
        got = F.pairwise_chamfer(A, B, chunk=chunk, block_entries=block_entries,
                                 backend=backend)
        assert got.shape == (7, 5)
        np.testing.assert_allclose(got.double().numpy(), expected, rtol=0, atol=ATOL)
    # The pairwise matrix's diagonal is the paired distance.
    np.testing.assert_allclose(F.pairwise_chamfer(A[:5], B, backend=backend).diagonal().numpy(),
                               F.chamfer_distance(A[:5], B, backend=backend).numpy(),
                               rtol=0, atol=ATOL)


@pytest.mark.parametrize("backend", BACKENDS)
def test_clouds_far_from_the_origin_keep_their_precision(backend):
    # In [99, 101]^3 the plain expansion would lose ~3 digits (|p|^2 ~ 3e4); the shift to
    # the clouds' box centre keeps the cube's accuracy.
    A, B = clouds(6, 3, 120, offset=100.0), clouds(7, 4, 100, offset=100.0)
    expected = np.array([[np_chamfer(x, y) for y in B.numpy()] for x in A.numpy()])
    got = F.pairwise_chamfer(A, B, backend=backend).double().numpy()
    np.testing.assert_allclose(got, expected, rtol=0, atol=ATOL)
    np.testing.assert_allclose(F.chamfer_distance(A, B[:3], backend=backend).double().numpy(),
                               expected.diagonal(), rtol=0, atol=ATOL)


def test_float64_clouds_are_computed_in_float64():
    A, B = clouds(8, 3, 80).double(), clouds(9, 2, 60).double()
    expected = np.array([[np_chamfer(x, y) for y in B.numpy()] for x in A.numpy()])
    got = F.pairwise_chamfer(A, B)
    assert got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=0)


@pytest.mark.skipif(_kernel.load() is None, reason="numba kernel unavailable")
def test_backends_agree_on_larger_clouds():
    A, B = clouds(10, 1, 2000), clouds(11, 2, 2000)
    kernel = F.pairwise_chamfer(A, B, backend="numba").double()
    torch_path = F.pairwise_chamfer(A, B, backend="torch").double()
    torch.testing.assert_close(kernel, torch_path, rtol=0, atol=ATOL)
    # "native" is the former name of the same backend; "auto" takes it for float32 CPU clouds.
    assert F.chamfer_backend() == "numba" and F.chamfer_backend("cpu", torch.float64) == "torch"
    torch.testing.assert_close(F.pairwise_chamfer(A, B, backend="native").double(), kernel,
                               rtol=0, atol=0)


def test_identical_clouds_are_at_distance_zero():
    a = clouds(12, 2, 500)
    for backend in ("torch", "auto"):
        assert F.chamfer_distance(a, a, backend=backend).abs().max() < ATOL


def test_empty_sets():
    a = clouds(13, 2, 10)
    assert F.chamfer_distance(a[:0], a[:0]).shape == (0,)
    assert F.pairwise_chamfer(a[:0], a).shape == (0, 2)
    assert F.pairwise_chamfer(a, a[:0]).shape == (2, 0)


def test_bad_clouds_are_a_clear_error():
    a = clouds(14, 2, 10)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        F.chamfer_distance(a[..., :2], a)
    with pytest.raises(ValueError, match="hold 2 and 1"):
        F.chamfer_distance(a, a[:1])
    bad = a.clone()
    bad[1, 3, 0] = float("nan")
    with pytest.raises(ValueError, match="B: cloud 1 has non-finite"):
        F.pairwise_chamfer(a, bad)
    with pytest.raises(RuntimeError, match="float32 CPU clouds only"):
        F.pairwise_chamfer(a.double(), a.double(), backend="numba")
    with pytest.raises(ValueError, match="without points"):
        F.pairwise_chamfer(a, a[:, :0])
    with pytest.raises(ValueError, match="backend"):
        F.pairwise_chamfer(a, a, backend="fast")


def test_kernel_switched_off_falls_back_to_torch(monkeypatch):
    from conftest import native_off
    native_off(monkeypatch, _kernel.KERNEL)
    monkeypatch.setattr(_kernel, "unavailable_reason", None)
    assert _kernel.load() is None and "DEEPCAD_LIT_NATIVE" in _kernel.unavailable_reason
    assert F.chamfer_backend() == "torch" and _kernel.describe()["path"] == "torch"
    a, b = clouds(15, 2, 50), clouds(16, 3, 40)
    expected = np.array([[np_chamfer(x, y) for y in b.numpy()] for x in a.numpy()])
    np.testing.assert_allclose(F.pairwise_chamfer(a, b).double().numpy(), expected,
                               rtol=0, atol=ATOL)
    for backend in ("numba", "native"):
        with pytest.raises(RuntimeError, match="unavailable: disabled by DEEPCAD_LIT_NATIVE"):
            F.pairwise_chamfer(a, b, backend=backend)


COMPILERS = ("cc", "gcc", "clang", "c99", "tcc")


def _run_kernel_copy(folder: Path, home: Path) -> dict:
    """Import a copy of the kernel module from ``folder`` in a fresh process (numpy and numba
    only) with HOME ``home`` and no C compiler on PATH (only the interpreter's folder), run it
    on two pairs, check them against the brute force; returns what the process reports."""
    bindir = os.path.dirname(sys.executable)
    assert not any(shutil.which(c, path=bindir) for c in COMPILERS)
    code = ("import json, shutil, sys\n"
            "import numpy as np\n"
            f"assert not any(shutil.which(c) for c in {COMPILERS!r})\n"
            f"sys.path.insert(0, {str(folder)!r})\n"
            "import _numba_chamfer as K\n"
            "rng = np.random.default_rng(0)\n"
            "a = rng.uniform(-1, 1, (2, 45, 3)).astype(np.float32)\n"
            "b = rng.uniform(-1, 1, (2, 29, 3)).astype(np.float32)\n"
            "X = np.ascontiguousarray(np.concatenate([a, (a * a).sum(-1, keepdims=True)], -1)"
            ".transpose(0, 2, 1))\n"
            "Y = np.ascontiguousarray(np.concatenate([-2 * b, (b * b).sum(-1, keepdims=True)],"
            " -1).transpose(0, 2, 1))\n"
            "out = np.empty(2)\n"
            "K.cd_pairs(X, Y, out)\n"
            "hits = sum(K.cd_pairs.stats.cache_hits.values())\n"
            "print(json.dumps(dict(caching=K.CACHING, hits=hits, cd=out.tolist(),"
            " a=a.tolist(), b=b.tolist())))\n")
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("NUMBA_") and k not in ("XDG_CACHE_HOME", "CC")}
    env["HOME"], env["PATH"] = str(home), bindir
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, cwd=str(home))
    assert run.returncode == 0, run.stderr[-2000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    expected = [np_chamfer(x, y) for x, y in zip(report["a"], report["b"])]
    np.testing.assert_allclose(report["cd"], expected, rtol=0, atol=ATOL)
    return report


def test_kernel_is_cached_and_works_from_a_read_only_install(tmp_path):
    # Writable install: the first process compiles (with no C compiler on PATH) and caches
    # next to the module, the second loads the machine code from there.
    writable, home = tmp_path / "writable", tmp_path / "home-writable"
    writable.mkdir()
    home.mkdir()
    shutil.copy(KERNEL_SOURCE, writable / "_numba_chamfer.py")
    first = _run_kernel_copy(writable, home)
    second = _run_kernel_copy(writable, home)
    assert first["caching"] and second["caching"]
    assert first["hits"] == 0 and second["hits"] == 1
    assert list((writable / "__pycache__").glob("_numba_chamfer.cd_pairs-*.nbi"))
    # Read-only install and home: numba finds no cache folder it can create and write (next
    # to the module, or ~/.cache/numba). Read-only modes stop a normal user; plain files where
    # those folders would go stop root too. The kernel is compiled in the process instead.
    readonly, home = tmp_path / "readonly", tmp_path / "home-readonly"
    readonly.mkdir()
    home.mkdir()
    shutil.copy(KERNEL_SOURCE, readonly / "_numba_chamfer.py")
    (readonly / "__pycache__").write_text("")
    (home / ".cache").write_text("")
    readonly.chmod(0o555)
    home.chmod(0o555)
    try:
        report = _run_kernel_copy(readonly, home)
    finally:
        readonly.chmod(0o755)
        home.chmod(0o755)
    assert report["caching"] is False and report["hits"] == 0
    assert (readonly / "__pycache__").is_file() and (home / ".cache").is_file()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    A, B = clouds(19, 5, 300), clouds(20, 6, 200)
    cpu = F.pairwise_chamfer(A, B, backend="torch")
    gpu = F.pairwise_chamfer(A.cuda(), B.cuda())
    assert gpu.device.type == "cuda"
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=0, atol=ATOL)
    torch.testing.assert_close(F.chamfer_distance(A.cuda(), B[:5].cuda()).cpu(),
                               cpu.diagonal(), rtol=0, atol=ATOL)


# --- summaries ------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 3, 9, 10, 11, 19, 20, 21, 37])
@pytest.mark.parametrize("proportion", [0.0, 0.1, 0.25])
def test_trimmed_mean_and_median_follow_scipy_and_numpy(n, proportion):
    x = np.random.default_rng(n).normal(size=n)
    assert float(F.trimmed_mean(torch.as_tensor(x), proportion)) == pytest.approx(
        scipy.stats.trim_mean(x, proportion), abs=1e-12)
    assert float(F.median(torch.as_tensor(x))) == pytest.approx(np.median(x), abs=1e-12)


def test_chamfer_metric_against_brute_force_over_several_updates():
    pred, target = clouds(21, 23, 120), clouds(22, 23, 90)
    metric = ChamferDistance()
    metric.update(pred[:0], target[:0])                       # B = 0 changes nothing
    for k in range(0, 23, 5):
        metric.update(pred[k:k + 5], target[k:k + 5])
    got = metric.compute()
    values = np.array([np_chamfer(x, y) for x, y in zip(pred.numpy(), target.numpy())])
    assert set(got) == {"median", "mean", "trimmed_mean"}
    assert float(got["median"]) == pytest.approx(np.median(values), abs=ATOL)
    assert float(got["mean"]) == pytest.approx(values.mean(), abs=ATOL)
    assert float(got["trimmed_mean"]) == pytest.approx(scipy.stats.trim_mean(values, 0.1),
                                                       abs=ATOL)
    # The 10 % trimmed mean of 23 values drops 2 each side, so it differs from the mean.
    assert abs(scipy.stats.trim_mean(values, 0.1) - values.mean()) > 10 * ATOL
    metric.reset()
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert all(v.isnan() for v in metric.compute().values())


def test_chamfer_metric_options():
    with pytest.raises(ValueError, match="trim_proportion"):
        ChamferDistance(trim_proportion=0.5)
    with pytest.raises(ValueError, match="backend"):
        ChamferDistance(backend="gpu")
    pred, target = clouds(23, 10, 40), clouds(24, 10, 40)
    values = np.array([np_chamfer(x, y) for x, y in zip(pred.numpy(), target.numpy())])
    metric = ChamferDistance(trim_proportion=0.2, backend="torch")
    metric.update(pred, target)
    assert float(metric.compute()["trimmed_mean"]) == pytest.approx(
        scipy.stats.trim_mean(values, 0.2), abs=ATOL)


# --- over all models, an invalid one included ------------------------------------------------

NAN = float("nan")


def test_chamfer_over_all_of_a_known_list():
    """7 models, 2 invalid (nan): sorted with the invalid ones as +inf the CDs are 5, 8, 12,
    20, 30, inf, inf (x 10^-3), so the median over all is the 4th, 20 x 10^-3, where the
    release's median over the 5 valid ones is 12; 20 x 10^-3 itself is close, so 4 of 7."""
    cd = torch.tensor([5, 12, 30, 8, NAN, 20, NAN], dtype=torch.float64) * 1e-3
    assert float(F.median(cd[~cd.isnan()])) == pytest.approx(12e-3)
    out = F.chamfer_over_all(cd)
    assert float(out["median_all"]) == pytest.approx(20e-3)
    assert float(out["close_share"]) == pytest.approx(4 / 7)
    assert F.is_close(cd).tolist() == [True, True, False, True, False, True, False]
    assert float(F.close_share(cd, close=10e-3)) == pytest.approx(2 / 7)
    # the same given as a mask of the models that have a distance
    present = ~cd.isnan()
    filled = torch.where(present, cd, torch.zeros_like(cd))
    assert float(F.median_all(filled, present)) == pytest.approx(20e-3)
    assert float(F.close_share(filled, present)) == pytest.approx(4 / 7)
    # an even count: the mean of the two middle values, numpy's convention
    assert float(F.median_all(torch.tensor([4., 1., NAN, 2.]))) == pytest.approx(3.0)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 9, 100])
def test_median_all_is_infinite_exactly_when_half_or_more_are_invalid(n):
    """For every count of invalid models k: the median over all is finite iff k < n / 2, and
    then it is numpy's median with the invalid ones as +inf."""
    rng = np.random.default_rng(n)
    for k in range(n + 1):
        cd = rng.uniform(0, 0.5, size=n)
        cd[rng.permutation(n)[:k]] = np.nan
        got = float(F.median_all(torch.as_tensor(cd)))
        assert np.isinf(got) == (2 * k >= n), (n, k, got)
        if 2 * k < n:
            assert got == pytest.approx(np.median(np.where(np.isnan(cd), np.inf, cd)))
        close = np.nan_to_num(cd, nan=np.inf) <= F.CLOSE_CD
        assert float(F.close_share(torch.as_tensor(cd))) == pytest.approx(close.mean())


def test_chamfer_over_all_edges_and_bad_input():
    assert F.median_all(torch.zeros(0)).isnan() and F.close_share(torch.zeros(0)).isnan()
    assert float(F.median_all(torch.tensor([NAN]))) == float("inf")
    assert float(F.close_share(torch.tensor([NAN, NAN]))) == 0.0
    with pytest.raises(ValueError, match="present"):
        F.median_all(torch.tensor([1., 2.]), torch.tensor([1, 0]))
    with pytest.raises(ValueError, match="present"):
        F.close_share(torch.tensor([1., 2.]), torch.tensor([True]))


def test_chamfer_over_all_metric_over_several_updates():
    """The metric gives what the functional gives on all its updates at once; a mask and
    nan mark the same models; reset empties it."""
    rng = np.random.default_rng(7)
    cd = rng.uniform(0, 0.06, size=23)
    cd[[1, 4, 9, 15]] = np.nan
    metric = ChamferOverAll()
    metric.update(torch.as_tensor(cd[:0]))                       # B = 0 changes nothing
    for k in range(0, 23, 5):
        chunk = torch.as_tensor(cd[k:k + 5])
        present = ~chunk.isnan()
        metric.update(torch.where(present, chunk, torch.full_like(chunk, 9.0)), present)
    got = metric.compute()
    want = F.chamfer_over_all(torch.as_tensor(cd))
    assert float(got["median_all"]) == pytest.approx(float(want["median_all"]), abs=1e-7)
    assert float(got["close_share"]) == pytest.approx(float(want["close_share"]))
    assert float(got["close_share"]) == pytest.approx(
        (np.nan_to_num(cd, nan=1.0) <= 0.02).sum() / 23)
    metric = ChamferOverAll(close=0.05)
    metric.update(torch.tensor([0.04, NAN, 0.06]))
    assert float(metric.compute()["close_share"]) == pytest.approx(1 / 3)
    assert float(metric.compute()["median_all"]) == pytest.approx(0.06)
    metric.reset()
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert all(v.isnan() for v in metric.compute().values())
    with pytest.raises(ValueError, match="close"):
        ChamferOverAll(close=-1.0)


# --- invalid ratio ---------------------------------------------------------------------------

def test_invalid_ratio_from_flags_and_counts():
    metric = InvalidRatio()
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert metric.compute().isnan()
    metric.update(torch.tensor([True, False, True]))
    metric.update(torch.zeros(0, dtype=torch.bool))
    metric.update(n_invalid=2, n_total=5)
    assert float(metric.compute()) == pytest.approx(3 / 8)
    assert float(F.invalid_ratio(torch.tensor([False, False, True]))) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="bool"):
        metric.update(torch.tensor([1, 0]))
    with pytest.raises(ValueError, match="n_invalid <= n_total"):
        metric.update(n_invalid=3, n_total=2)
    with pytest.raises(ValueError, match="not both"):
        metric.update(torch.tensor([True]), n_invalid=0, n_total=1)
    with pytest.raises(ValueError, match="both n_invalid and n_total"):
        metric.update(n_invalid=1)
