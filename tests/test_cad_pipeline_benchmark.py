"""benchmarks/cad_pipeline.py: its release-way baselines build what ours builds, and its last
line is the JSON of the figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.cad import load_json
from deepcad_lit.cad.solid import build_solid
from conftest import load_benchmark

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cad_pipeline.py"


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("cad_pipeline")


def test_plain_baselines_build_and_sample_the_same_models(bench, deepcad_json_dir):
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    compared = 0
    for path in sorted(deepcad_json_dir.glob("*.json"))[::100]:
        try:
            vec = load_json(path).to_vector("release")
            ours = build_solid(vec)
            plain = bench.plain_solid(vec)
        except Exception:                                # invalid one way or the other
            continue
        props = GProp_GProps()
        BRepGProp.VolumeProperties_s(plain, props)
        assert props.Mass() == pytest.approx(ours.volume, rel=1e-4), path.name
        pts = bench.plain_points(ours)
        bb = ours.bounding_box(optimal=True)
        assert pts.shape == (bench.N_POINTS, 3)
        assert np.all(pts >= np.array([bb.min.X, bb.min.Y, bb.min.Z]) - 2e-3)
        assert np.all(pts <= np.array([bb.max.X, bb.max.Y, bb.max.Z]) + 2e-3)
        compared += 1
    assert compared >= 8


def test_interleaved_counts_failures_and_times_each_way(bench):
    def bad(x):
        raise RuntimeError("no")
    seconds, ok = bench.interleaved({"good": lambda x: x, "bad": bad}, [1, 2, 3])
    assert ok == {"good": 3, "bad": 0} and set(seconds) == {"good", "bad"}
    assert all(v >= 0 for v in seconds.values())



def test_interleaved_rates_name_each_way_s_figures(bench, monkeypatch):
    """Rates per way, times over ours', in the order of the JSON line."""
    seconds = {"ours": 2.0, "plain": 3.0, "release_file": 8.0}
    successes = {"ours": 4, "plain": 3, "release_file": 4}
    monkeypatch.setattr(bench, "interleaved", lambda ways, items: (seconds, successes))
    ways = {"ours": None, "plain": None, "release_file": None}
    figures, ok = bench.interleaved_rates("points", ways, [0] * 4)
    assert list(figures.items()) == [("points_rate", 2.0), ("points_plain_rate", 4 / 3),
                                     ("points_ratio", 1.5), ("points_release_file_rate", 0.5),
                                     ("points_release_file_ratio", 4.0)]
    assert ok == {"ours": 4, "plain": 3, "release_file": 4}

@pytest.mark.slow
def test_the_last_line_is_the_json_of_the_figures(deepcad_json_dir):
    out = subprocess.run([sys.executable, str(SCRIPT), "--json-dir", str(deepcad_json_dir),
                          "--limit", "30", "--no-all-cores", "--accuracy-models", "2"],
                         capture_output=True, text=True, check=True, timeout=600).stdout
    figures = json.loads(out.strip().splitlines()[-1])
    for key in ("vec2solid_ratio", "points_ratio", "cpu", "vec2solid_rate", "vec2solid_plain_rate",
                "points_rate", "points_plain_rate", "cd_excess_mean"):
        assert key in figures
    assert figures["vec2solid_ratio"] > 0 and figures["points_ratio"] > 0
    assert figures["vec2solid_valid"] >= figures["vec2solid_models"] - 3
