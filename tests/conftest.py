"""Shared fixtures: the real data of ../shared/data, or a clear skip (a failure under CI)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("DEEPCAD_SHARED", ROOT.parent / "shared" / "data"))


def convert_vectors(paths) -> dict:
    """{stem: release vector} of the JSON files among ``paths`` that convert."""
    from deepcad_lit.cad import CADFormatError, load_json
    out = {}
    for path in paths:
        try:
            out[path.stem] = load_json(path).to_vector("release")
        except CADFormatError:
            pass
    return out


def _require(path: Path) -> Path:
    if not path.exists():
        msg = (f"real data not found at {path} (the project's ../shared/data); "
               "set DEEPCAD_SHARED to its folder to run these tests")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + " -- under CI=true it must be present")
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (skips where absent, fails where CI=true)."""
    return _require(SHARED)


@pytest.fixture(scope="session")
def deepcad_json_dir(shared_data) -> Path:
    return _require(shared_data / "deepcad" / "cad_json" / "0001")


@pytest.fixture(scope="session")
def reference_dir(shared_data) -> Path:
    return _require(shared_data / "deepcad" / "reference")


@pytest.fixture(scope="session")
def split_file(shared_data) -> Path:
    return _require(shared_data / "deepcad" / "train_val_test_split.json")


@pytest.fixture(scope="session")
def fusion360_dir(shared_data) -> Path:
    return _require(shared_data / "fusion360")
