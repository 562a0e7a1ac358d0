"""An optional compiled CPU kernel for the hot path of COV / MMD: the Chamfer distances of
every pair of a tile of clouds.

Why: on CPU the torch formulation (one small matrix product per block, then ``amin`` both
ways) is bound by writing and re-reading the distance matrix, ~1 ns an entry a core, i.e.
~250 pairs/s of 2,000-point clouds; the release's protocol is 9 million pairs. This kernel
keeps each distance in registers: it evaluates the same expansion
``|a|^2 + |b|^2 - 2 a.b`` (same numerics as the torch path, float32) with fused
multiply-adds and takes both minima from it, ~5-7x faster on one core.

How: the C source below is compiled once per machine with the system C compiler (``$CC``,
else ``cc`` / ``gcc`` / ``clang``) into ``$DEEPCAD_LIT_CACHE`` (default
``~/.cache/deepcad_lit/kernels``), written atomically, and loaded with ctypes (whose calls
release the GIL, so threads run tiles in parallel). Where there is no compiler, the build
fails, the platform is not x86-64 / arm64, or ``DEEPCAD_LIT_NATIVE=0``, :func:`load` returns
None and the callers use the torch path: results agree either way (see the tests).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import torch
from torch import Tensor

# Lanes of Y processed per pass over the points of X (3 AVX vectors); the packed Y clouds
# are padded to a multiple of this with points at infinity.
LANES = 24

_SOURCE = r"""
/* Chamfer distances of every pair of a tile.  X: ca clouds, each 4 rows of n floats
   (x, y, z, |p|^2).  Y: cb clouds, each 4 rows of mp floats (-2x, -2y, -2z, |q|^2), the lanes
   from m to mp padded with |q|^2 = +inf.  out[i * cb + j] = mean_k max(rowmin_k, 0)
   + mean_l max(colmin_l, 0).  scratch: 8 n floats; colmin: mp floats. */
#include <math.h>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define DEEPCAD_SIMD 1

static inline float hmin8(__m256 v) {
    __m128 lo = _mm256_castps256_ps128(v), hi = _mm256_extractf128_ps(v, 1);
    lo = _mm_min_ps(lo, hi);
    lo = _mm_min_ps(lo, _mm_movehl_ps(lo, lo));
    lo = _mm_min_ss(lo, _mm_shuffle_ps(lo, lo, 1));
    return _mm_cvtss_f32(lo);
}

static void nn_pair(const float *x, long n, const float *y, long mp,
                    float *rowmin, float *colmin, float *scratch) {
    const float *x0 = x, *x1 = x + n, *x2 = x + 2 * n, *x3 = x + 3 * n;
    const float *y0 = y, *y1 = y + mp, *y2 = y + 2 * mp, *y3 = y + 3 * mp;
    const __m256 inf = _mm256_set1_ps(INFINITY);
    for (long i = 0; i < n; i++) _mm256_storeu_ps(scratch + 8 * i, inf);
    for (long j = 0; j < mp; j += 24) {
        __m256 bx0 = _mm256_loadu_ps(y0 + j), by0 = _mm256_loadu_ps(y1 + j);
        __m256 bz0 = _mm256_loadu_ps(y2 + j), bn0 = _mm256_loadu_ps(y3 + j);
        __m256 bx1 = _mm256_loadu_ps(y0 + j + 8), by1 = _mm256_loadu_ps(y1 + j + 8);
        __m256 bz1 = _mm256_loadu_ps(y2 + j + 8), bn1 = _mm256_loadu_ps(y3 + j + 8);
        __m256 bx2 = _mm256_loadu_ps(y0 + j + 16), by2 = _mm256_loadu_ps(y1 + j + 16);
        __m256 bz2 = _mm256_loadu_ps(y2 + j + 16), bn2 = _mm256_loadu_ps(y3 + j + 16);
        __m256 c0 = inf, c1 = inf, c2 = inf;
        for (long i = 0; i < n; i++) {
            __m256 ax = _mm256_broadcast_ss(x0 + i), ay = _mm256_broadcast_ss(x1 + i);
            __m256 az = _mm256_broadcast_ss(x2 + i), an = _mm256_broadcast_ss(x3 + i);
            __m256 d0 = _mm256_fmadd_ps(bx0, ax, _mm256_fmadd_ps(by0, ay,
                        _mm256_fmadd_ps(bz0, az, _mm256_add_ps(bn0, an))));
            __m256 d1 = _mm256_fmadd_ps(bx1, ax, _mm256_fmadd_ps(by1, ay,
                        _mm256_fmadd_ps(bz1, az, _mm256_add_ps(bn1, an))));
            __m256 d2 = _mm256_fmadd_ps(bx2, ax, _mm256_fmadd_ps(by2, ay,
                        _mm256_fmadd_ps(bz2, az, _mm256_add_ps(bn2, an))));
            c0 = _mm256_min_ps(c0, d0);
            c1 = _mm256_min_ps(c1, d1);
            c2 = _mm256_min_ps(c2, d2);
            __m256 r = _mm256_loadu_ps(scratch + 8 * i);
            r = _mm256_min_ps(r, _mm256_min_ps(_mm256_min_ps(d0, d1), d2));
            _mm256_storeu_ps(scratch + 8 * i, r);
        }
        _mm256_storeu_ps(colmin + j, c0);
        _mm256_storeu_ps(colmin + j + 8, c1);
        _mm256_storeu_ps(colmin + j + 16, c2);
    }
    for (long i = 0; i < n; i++) rowmin[i] = hmin8(_mm256_loadu_ps(scratch + 8 * i));
}

#else
#define DEEPCAD_SIMD 0

static void nn_pair(const float *x, long n, const float *y, long mp,
                    float *rowmin, float *colmin, float *scratch) {
    const float *x0 = x, *x1 = x + n, *x2 = x + 2 * n, *x3 = x + 3 * n;
    const float *y0 = y, *y1 = y + mp, *y2 = y + 2 * mp, *y3 = y + 3 * mp;
    (void)scratch;
    for (long j = 0; j < mp; j++) colmin[j] = INFINITY;
    for (long i = 0; i < n; i++) {
        float best = INFINITY;
        for (long j = 0; j < mp; j++) {
            float d = fmaf(y0[j], x0[i], fmaf(y1[j], x1[i], fmaf(y2[j], x2[i], y3[j] + x3[i])));
            best = d < best ? d : best;
            colmin[j] = d < colmin[j] ? d : colmin[j];
        }
        rowmin[i] = best;
    }
}
#endif

int deepcad_simd(void) { return DEEPCAD_SIMD; }

static double pair_cd(const float *x, long n, const float *y, long mp, long m,
                      float *rowmin, float *colmin, float *scratch) {
    nn_pair(x, n, y, mp, rowmin, colmin, scratch);
    double s_row = 0.0, s_col = 0.0;
    for (long k = 0; k < n; k++) s_row += rowmin[k] > 0.0f ? rowmin[k] : 0.0f;
    for (long k = 0; k < m; k++) s_col += colmin[k] > 0.0f ? colmin[k] : 0.0f;
    return s_row / (double)n + s_col / (double)m;
}

/* Every pair of the tile: out (ca, cb). */
void deepcad_cd_tile(const float *X, long ca, long n, const float *Y, long cb, long mp, long m,
                     double *out, float *rowmin, float *colmin, float *scratch) {
    for (long i = 0; i < ca; i++)
        for (long j = 0; j < cb; j++)
            out[i * cb + j] = pair_cd(X + i * 4 * n, n, Y + j * 4 * mp, mp, m,
                                      rowmin, colmin, scratch);
}

/* Paired clouds: out[p] = CD(X[p], Y[p]). */
void deepcad_cd_pairs(const float *X, long n_pairs, long n, const float *Y, long mp, long m,
                      double *out, float *rowmin, float *colmin, float *scratch) {
    for (long p = 0; p < n_pairs; p++)
        out[p] = pair_cd(X + p * 4 * n, n, Y + p * 4 * mp, mp, m, rowmin, colmin, scratch);
}
"""

_lock = threading.Lock()
_loaded: ctypes.CDLL | None = None
_tried = False
#: Why the kernel is not in use (None while it is, or before the first try).
unavailable_reason: str | None = None


def _cache_dir() -> Path:
    root = os.environ.get("DEEPCAD_LIT_CACHE")
    if root:
        return Path(root) / "kernels"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "deepcad_lit" / "kernels"


def _cpu_name() -> str:
    """The CPU's model and feature flags (part of the cache key: the kernel is built with
    ``-march=native``, so a cached build must not be run on a CPU with fewer features)."""
    lines = []
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith(("model name", "flags", "Features", "CPU part")):
                    lines.append(line.strip())
                elif not line.strip() and lines:
                    break                           # the first processor is enough
    except OSError:
        pass
    return "\n".join(lines) or f"{platform.processor()} {platform.platform()}"


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _build(cc: str, target: Path) -> None:
    """Compile the kernel to ``target`` atomically (temp file + os.replace)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as tmp:
        src = Path(tmp) / "chamfer_kernel.c"
        src.write_text(_SOURCE)
        lib = Path(tmp) / target.name
        errors = []
        for flags in (["-O3", "-march=native"], ["-O3"]):
            cmd = [cc, *flags, "-shared", "-fPIC", "-std=c99", "-o", str(lib), str(src), "-lm"]
            result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            if result.returncode == 0:
                os.replace(lib, target)
                return
            errors.append(result.stderr.strip()[-500:])
        raise RuntimeError("C compiler failed: " + " | ".join(errors))


def load() -> ctypes.CDLL | None:
    """The compiled kernel, built on first use; None where it cannot be had (see
    :data:`unavailable_reason`)."""
    global _loaded, _tried, unavailable_reason
    if _tried:
        return _loaded
    with _lock:
        if _tried:
            return _loaded
        try:
            if os.environ.get("DEEPCAD_LIT_NATIVE", "1").strip().lower() in ("0", "false", "no"):
                raise RuntimeError("disabled by DEEPCAD_LIT_NATIVE=0")
            if platform.machine().lower() not in ("x86_64", "amd64", "arm64", "aarch64"):
                raise RuntimeError(f"platform {platform.machine()} not supported")
            if sys.platform == "win32":
                raise RuntimeError("not built on Windows")
            cc = _compiler()
            if cc is None:
                raise RuntimeError("no C compiler found ($CC, cc, gcc, clang)")
            key = hashlib.sha256("\0".join([_SOURCE, cc, platform.machine(), _cpu_name()])
                                 .encode()).hexdigest()[:16]
            target = _cache_dir() / f"chamfer-{key}.so"
            if not target.exists():
                _build(cc, target)
            lib = ctypes.CDLL(str(target))
            lib.deepcad_cd_tile.restype = None
            lib.deepcad_cd_tile.argtypes = [
                ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p, ctypes.c_long,
                ctypes.c_long, ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p,
                ctypes.c_void_p, ctypes.c_void_p]
            lib.deepcad_cd_pairs.restype = None
            lib.deepcad_cd_pairs.argtypes = [
                ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p, ctypes.c_long,
                ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                ctypes.c_void_p]
            lib.deepcad_simd.restype = ctypes.c_int
            _loaded = lib
        except (OSError, RuntimeError, subprocess.SubprocessError) as e:
            unavailable_reason = str(e)
            _loaded = None
        _tried = True
        return _loaded


def pack_rows(a: Tensor) -> Tensor:
    """(ca, N, 3) float32 -> (ca, 4, N): x, y, z, |p|^2 (the kernel's X)."""
    return torch.cat([a, (a * a).sum(-1, keepdim=True)], dim=-1).transpose(1, 2).contiguous()


def pack_cols(b: Tensor) -> Tensor:
    """(cb, M, 3) float32 -> (cb, 4, MP): -2x, -2y, -2z, |q|^2, padded to a multiple of
    :data:`LANES` with points at infinity (they never win a minimum)."""
    cb, m = b.shape[:2]
    mp = -(-m // LANES) * LANES
    out = torch.zeros(cb, 4, mp, dtype=torch.float32)
    out[:, 3, m:] = float("inf")
    out[:, :3, :m] = (-2 * b).transpose(1, 2)
    out[:, 3, :m] = (b * b).sum(-1)
    return out


def cd_tile(lib: ctypes.CDLL, left: Tensor, right: Tensor, m: int) -> Tensor:
    """CD of every pair of a packed tile: ``left`` (ca, 4, N), ``right`` (cb, 4, MP) ->
    (ca, cb) float64. Releases the GIL while it runs."""
    ca, _, n = left.shape
    cb, _, mp = right.shape
    out = torch.empty(ca, cb, dtype=torch.float64)
    rowmin = torch.empty(n, dtype=torch.float32)
    colmin = torch.empty(mp, dtype=torch.float32)
    scratch = torch.empty(8 * n, dtype=torch.float32)
    lib.deepcad_cd_tile(left.data_ptr(), ca, n, right.data_ptr(), cb, mp, m, out.data_ptr(),
                        rowmin.data_ptr(), colmin.data_ptr(), scratch.data_ptr())
    return out


def cd_pairs(lib: ctypes.CDLL, left: Tensor, right: Tensor, m: int) -> Tensor:
    """CD of paired packed clouds: ``left`` (P, 4, N), ``right`` (P, 4, MP) -> (P,) float64.
    Releases the GIL while it runs."""
    n_pairs, _, n = left.shape
    mp = right.shape[2]
    out = torch.empty(n_pairs, dtype=torch.float64)
    rowmin = torch.empty(n, dtype=torch.float32)
    colmin = torch.empty(mp, dtype=torch.float32)
    scratch = torch.empty(8 * n, dtype=torch.float32)
    lib.deepcad_cd_pairs(left.data_ptr(), n_pairs, n, right.data_ptr(), mp, m, out.data_ptr(),
                         rowmin.data_ptr(), colmin.data_ptr(), scratch.data_ptr())
    return out
