"""Shared fixtures: the real data of ../shared/data, or a clear skip (a failure under CI)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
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


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` as a module (the scripts are not a package), for tests of
    their functions; each call executes the file afresh."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(f"{name}_benchmark",
                                                  ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def native_off(monkeypatch, kernel) -> None:
    """``DEEPCAD_LIT_NATIVE=0`` for this test, and ``kernel`` (a
    :class:`deepcad_lit.native.NativeKernel`) to be loaded again under it; both as before
    after the test."""
    monkeypatch.setenv("DEEPCAD_LIT_NATIVE", "0")
    for name in ("tried", "module", "reason"):
        monkeypatch.setattr(kernel, name, {"tried": False}.get(name))


def tiny_autoencoder_ckpt(path: Path) -> Path:
    """A checkpoint of an untrained tiny autoencoder (representation ``ours``, d_z 16) at
    ``path``, as a trainer writes it: for tests of the plumbing, whose numbers mean nothing."""
    import lightning as L
    import torch

    from deepcad_lit.lit.autoencoder import CADAutoencoder
    from deepcad_lit.models.autoencoder import CADTransformer

    torch.manual_seed(0)
    model = CADAutoencoder(CADTransformer(d_model=32, n_heads=2, n_layers_enc=1,
                                          n_layers_dec=1, dim_ff=32, d_z=16, arg_embed_dim=8))
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(model)
    trainer.save_checkpoint(path)
    return path


# --- small solids (the tests of cad.mesh and cad.points) ----------------------------------

def solid_of(loop, height: float):
    """The solid of ``loop`` (a :class:`deepcad_lit.cad.Loop`) on the world XY plane,
    extruded ``height`` one-sided as a new body."""
    from deepcad_lit.cad import CADSequence, Extrude, Profile, SketchPlane
    from deepcad_lit.cad.solid import build_solid
    xy = SketchPlane(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                     np.array([0, 0, 1.0]))
    prof = Profile([loop])
    return build_solid(CADSequence([Extrude(prof, xy, prof.bbox_size(), height)], None, True, "t"))


def box(w, d, h):
    """A ``w`` x ``d`` x ``h`` box with a corner at the origin."""
    from deepcad_lit.cad import Line, Loop
    pts = [np.array(q, dtype=float) for q in ((0, 0), (w, 0), (w, d), (0, d))]
    return solid_of(Loop([Line(pts[k - 1], pts[k]) for k in range(4)]), h)


def cylinder(r, h):
    """A cylinder of radius ``r`` and height ``h`` on the origin."""
    from deepcad_lit.cad import Circle, Loop
    return solid_of(Loop([Circle(np.zeros(2), r)]), h)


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
