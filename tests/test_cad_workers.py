"""The fault-isolated pool and the cloud cache of ``deepcad_lit.cad.workers``.

Stand-in jobs (top level, so the workers can unpickle them) misbehave on purpose: one model
segfaults its worker, one hangs, one is a bad model; the run must go on and say which is which.
"""

from __future__ import annotations

import ctypes
import time
from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, macro as M, read_vec
from deepcad_lit.cad.workers import (CloudCache, build_and_sample, canonical_vector, cloud_key,
                                     failure_class, sample_clouds, summarize)

OK, SEGFAULT, HANG, BAD_MODEL, PY_ERROR = range(5)


def _item(behaviour: int, value: int) -> np.ndarray:
    """A stand-in 'model': a (2, 17) int array; column 1 of row 0 says how the job behaves."""
    vec = np.full((2, M.N_COLS), value, dtype=np.int64)
    vec[:, 0] = M.LINE_IDX
    vec[0, 1] = behaviour
    return vec


def misbehaving_job(vec: np.ndarray, n_points: int, seed: int) -> np.ndarray:
    """Points that depend on the input and the seed, or one of the ways a kernel fails."""
    behaviour, value = int(vec[0, 1]), int(vec[1, 1])
    if behaviour == SEGFAULT:
        ctypes.string_at(0)                 # a real segfault: reads address 0
    elif behaviour == HANG:
        time.sleep(600)
    elif behaviour == BAD_MODEL:
        raise CADFormatError("row 3: curve before any SOL", f"model {value}")
    elif behaviour == PY_ERROR:
        raise ZeroDivisionError("division by zero")
    rng = np.random.default_rng([value, seed])
    return rng.random((n_points, 3)) + value


def _expected(value: int, n_points: int, seed: int) -> np.ndarray:
    return (np.random.default_rng([value, seed]).random((n_points, 3)) + value).astype(np.float32)


def test_a_segfault_and_a_hang_cost_one_model_each():
    behaviours = [OK, SEGFAULT, OK, HANG, BAD_MODEL, OK, PY_ERROR, OK, OK]
    items = [_item(b, v) for v, b in enumerate(behaviours)]
    t0 = time.monotonic()
    results = sample_clouds(items, n_points=7, seed=3, workers=2, timeout=2, job=misbehaving_job)
    elapsed = time.monotonic() - t0
    assert len(results) == len(items)
    for value, (b, r) in enumerate(zip(behaviours, results)):
        if b == OK:
            assert r.valid and r.reason is None
            np.testing.assert_array_equal(r.points, _expected(value, 7, 3))  # input order kept
        else:
            assert not r.valid and r.points is None
    assert results[1].reason == "worker crashed (signal 11)"
    assert results[3].reason == "timeout after 2s"
    assert results[4].reason == "row 3: curve before any SOL"
    assert results[6].reason == "ZeroDivisionError: division by zero"
    totals = summarize(results)
    assert (totals["models"], totals["valid"], totals["invalid"]) == (9, 5, 4)
    assert totals["failures"] == {"worker crashed": 1, "timeout": 1,
                                  "curve before any SOL": 1, "ZeroDivisionError": 1}
    assert elapsed < 60     # the hung worker was killed, not waited for


def test_keyed_items_come_back_keyed_and_inline_mode_agrees():
    items = {f"00{v}": _item(OK if v % 3 else BAD_MODEL, v) for v in range(6)}
    pooled = sample_clouds(items, n_points=5, seed=0, workers=2, job=misbehaving_job)
    inline = sample_clouds(items, n_points=5, seed=0, workers=0, job=misbehaving_job)
    assert list(pooled) == list(items) == list(inline)
    for key in items:
        assert pooled[key].reason == inline[key].reason
        if pooled[key].valid:
            np.testing.assert_array_equal(pooled[key].points, inline[key].points)
    assert summarize(pooled)["invalid"] == 2


def test_cache_hits_rebuilds_corrupt_entries_and_skips_timeouts(tmp_path):
    behaviours = [OK, OK, BAD_MODEL, HANG]
    items = [_item(b, v) for v, b in enumerate(behaviours)]
    kw = dict(n_points=4, seed=1, workers=2, timeout=1.5, job=misbehaving_job, cache_dir=tmp_path)
    first = sample_clouds(items, **kw)
    assert not any(r.cached for r in first)
    assert [failure_class(r.reason) for r in first if not r.valid] == [
        "curve before any SOL", "timeout"]

    second = sample_clouds(items, **kw)
    # points and the kernel's verdicts come from the cache; the timeout is retried
    assert [r.cached for r in second] == [True, True, True, False]
    np.testing.assert_array_equal(second[0].points, first[0].points)
    assert second[2].reason == first[2].reason and second[3].reason == "timeout after 1.5s"

    # a corrupt entry is rebuilt, not fatal
    cache = CloudCache(tmp_path)
    entry = cache.path(cloud_key(items[1], 4, 1, misbehaving_job))
    entry.write_bytes(b"not an h5 file")
    with pytest.warns(RuntimeWarning, match="unreadable"):
        third = sample_clouds(items[:2], **kw)
    assert [r.cached for r in third] == [True, False]
    np.testing.assert_array_equal(third[1].points, first[1].points)
    assert cache.get(cloud_key(items[1], 4, 1, misbehaving_job)).cached
    assert not list(Path(tmp_path).rglob(".tmp-*"))          # no half-written files left


def test_cache_key_is_content_and_settings():
    vec = _item(OK, 5)
    vec = np.concatenate([vec, M.eos_row()[None]])
    padded = M.pad_vector(vec)
    assert np.array_equal(canonical_vector(padded), vec)
    assert cloud_key(vec, 2000, 0) == cloud_key(padded, 2000, 0)
    assert cloud_key(vec, 2000, 0) != cloud_key(vec, 2000, 1)
    assert cloud_key(vec, 2000, 0) != cloud_key(vec, 1000, 0)
    assert cloud_key(vec, 2000, 0) != cloud_key(vec, 2000, 0, misbehaving_job)
    other = vec.copy()
    other[1, 2] += 1
    assert cloud_key(vec, 2000, 0) != cloud_key(other, 2000, 0)


def test_real_models_through_the_pool(reference_dir, deepcad_json_dir):
    """The default job on real data: a vector, a vector file and a JSON model agree in space."""
    pytest.importorskip("deepcad_lit.cad.points")
    vec_file = reference_dir / "cad_vec" / "00010001.h5"
    json_file = deepcad_json_dir / "00010001.json"
    if not vec_file.exists():
        vec_file = next(iter(sorted((reference_dir / "cad_vec").glob("*.h5"))))
        json_file = reference_dir / "cad_json" / f"{vec_file.stem}.json"
    items = [read_vec(vec_file), vec_file, json_file, np.zeros((3, M.N_COLS), np.int64)]
    results = sample_clouds(items, n_points=500, seed=0, workers=2, timeout=60)
    assert [r.valid for r in results] == [True, True, True, False]
    np.testing.assert_array_equal(results[0].points, results[1].points)
    assert results[0].points.shape == (500, 3) and results[0].points.dtype == np.float32
    # normalised space: inside the cube, and the JSON solid where its quantised vector is
    for r in results[:3]:
        assert np.abs(r.points).max() <= 1.0 + 1e-6
    box_vec = np.ptp(results[0].points, axis=0)
    box_json = np.ptp(results[2].points, axis=0)
    np.testing.assert_allclose(box_vec, box_json, atol=0.05)
    # the same job inline: the same cloud, up to the kernel's last-bit noise on zero coordinates
    np.testing.assert_allclose(build_and_sample(items[0], 500, 0), results[0].points, rtol=0, atol=1e-12)
