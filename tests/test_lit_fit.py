"""The fit-checked decode (deepcad_lit.lit.fit), its retrieval index (deepcad_lit.data.retrieval)
and the worker job that places a candidate in the input's frame (deepcad_lit.cad.fit)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from deepcad_lit.cad import macro as M
from deepcad_lit.cad.errors import CADError, CADFormatError


def _sequence(loop, height):
    from deepcad_lit.cad import CADSequence, Extrude, Profile, SketchPlane
    xy = SketchPlane(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                     np.array([0, 0, 1.0]))
    prof = Profile([loop])
    return CADSequence([Extrude(prof, xy, prof.bbox_size(), height)], None, True, "t")


def _vector(seq) -> np.ndarray:
    return M.pad_vector(seq.normalize().to_vector("release"))


@pytest.fixture(scope="module")
def shapes() -> dict[str, np.ndarray]:
    """Release vectors (60, 17) of a flat plate, a tall cylinder, and one that builds nothing
    (a sketch with no extrusion)."""
    from deepcad_lit.cad import Circle, Line, Loop
    pts = [np.array(q, float) for q in ((0, 0), (4, 0), (4, 1), (0, 1))]
    plate = _vector(_sequence(Loop([Line(pts[k - 1], pts[k]) for k in range(4)]), 0.3))
    cylinder = _vector(_sequence(Loop([Circle(np.zeros(2), 1.0)]), 3.0))
    broken = cylinder.copy()
    broken[2:] = M.pad_vector(np.zeros((0, M.N_COLS), np.int64))[:58]   # SOL, circle, EOS...
    return {"plate": plate, "cylinder": cylinder, "broken": broken}


def _cloud_of(vec: np.ndarray, n: int = 2048, seed: int = 7, scale: float = 30.0,
              shift=(5.0, -2.0, 1.0)) -> np.ndarray:
    """A scan of ``vec``'s solid at another scale and place (its own draw of points)."""
    from deepcad_lit.cad.points import sample_points
    from deepcad_lit.cad.solid import build_solid
    return np.asarray(sample_points(build_solid(vec), n, seed)) * scale + np.asarray(shift)


class _Decoder(torch.nn.Module):
    """A stand-in point-cloud module: the rules decode gives ``rules``, the argmax
    ``argmax``, whatever the latent."""

    def __init__(self, rules: np.ndarray, argmax: np.ndarray, d_z: int = 4):
        super().__init__()
        self.vecs = {"rules": rules, "argmax": argmax}
        self.d_z = d_z
        self.w = torch.nn.Parameter(torch.zeros(1))

    def forward(self, points):
        return torch.zeros(len(points), self.d_z)

    def decode_vectors(self, z, decode="argmax"):
        return torch.as_tensor(np.stack([self.vecs[decode]] * len(z)))


# --- the retrieval index ------------------------------------------------------------------

def test_the_index_keeps_every_vector_and_finds_the_nearest(tmp_path, shapes):
    from deepcad_lit.data.retrieval import RetrievalIndex, read_index, write_index
    rng = np.random.default_rng(0)
    z = rng.uniform(-1, 1, (300, 8)).astype(np.float32)
    vecs = [shapes["plate"] if i % 2 else shapes["cylinder"] for i in range(300)]
    index = RetrievalIndex.of([f"m{i:03d}" for i in range(300)], z, vecs, "abc")
    back = read_index(write_index(tmp_path / "index.h5", index))
    assert back.ids == index.ids and back.ae_sha256 == "abc" and back.split == "train"
    for i in (0, 1, 299):
        np.testing.assert_array_equal(back.vector(i), vecs[i])
    q = rng.uniform(-1, 1, (5, 8)).astype(np.float32)
    got, dist = back.nearest(q, 7, block=64)          # in blocks: the same as all at once
    brute = ((q[:, None] - back.z[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(got, np.argsort(brute, axis=1, kind="stable")[:, :7])
    np.testing.assert_allclose(dist, np.sort(brute, axis=1)[:, :7], rtol=1e-4, atol=1e-5)
    assert back.nearest(q, 1000)[0].shape == (5, 300)       # never more than it holds


def test_a_file_that_is_not_an_index_names_itself(tmp_path):
    from deepcad_lit.data.retrieval import read_index
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(CADFormatError, match="bad.h5"):
        read_index(bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_index(tmp_path / "none.h5")


# --- the worker job -----------------------------------------------------------------------

def test_a_candidate_lies_in_the_frame_its_input_is_read_in(shapes):
    """framed_samples: the candidate's surface in its own box frame, which is where
    task=pc2cad's placement puts it in the input's box frame: centred, half-extent 0.75."""
    from deepcad_lit.cad.fit import framed_samples
    pts = framed_samples(shapes["plate"], 500, 0)
    assert pts.shape == (500, 3) and pts.dtype == np.float32
    lo, hi = pts.min(0), pts.max(0)
    assert np.abs((lo + hi) / 2).max() < 0.02 and (hi - lo).max() / 2 == pytest.approx(0.75,
                                                                                       abs=0.01)
    with pytest.raises(CADError, match="no extrusion"):
        framed_samples(shapes["broken"], 100, 0)


def _sleepy(payload, n_points, seed):
    time.sleep(float(payload))
    return np.zeros((n_points, 3), np.float32)


def test_a_run_s_time_limit_ends_the_last_tasks_not_the_first():
    """Counted from the first worker's start (the pool's start-up aside): two quick tasks
    done, the slow ones after them cut."""
    from deepcad_lit.cad.workers import TIME_LIMIT_REASON, run_jobs
    results = {}
    started = []
    run_jobs([0.0, 0.0, 3.0, 3.0, 3.0], _sleepy, 4, 0, 1, None,
             lambda i, r: (results.__setitem__(i, r), started.append(time.monotonic())),
             time_limit=1.5)
    assert started[-1] - started[0] < 3              # not the 9 s the slow tasks would take
    assert results[0].valid and results[1].valid
    assert all(results[i].reason == TIME_LIMIT_REASON for i in (2, 3, 4))


# --- candidates and the check -------------------------------------------------------------

def test_candidates_are_distinct_in_the_order_of_their_sources(shapes):
    from deepcad_lit.data.retrieval import RetrievalIndex
    from deepcad_lit.lit.fit import FitOptions, propose
    module = _Decoder(shapes["cylinder"], shapes["cylinder"])        # argmax == rules
    index = RetrievalIndex.of(["a", "b", "c"], np.eye(3, 4, dtype=np.float32),
                              [shapes["plate"], shapes["cylinder"], shapes["broken"]], "x")
    z = torch.zeros(2, 4)
    opts = FitOptions(sources=("rules", "argmax", "retrieval", "noise"), retrieval=3,
                      noise_scales=(0.1,), noise_draws=2)
    (first, second) = propose(module, z, opts, index)
    assert [s for _, s in first] == ["rules", "retrieval a", "retrieval c"]   # one cylinder
    assert [s for _, s in second] == [s for _, s in first]
    capped = propose(module, z, FitOptions(sources=("retrieval", "rules"), retrieval=3,
                                           candidates=2), index)[0]
    assert [s for _, s in capped] == ["retrieval a", "retrieval b"]
    with pytest.raises(ValueError, match="fit sources"):
        FitOptions(sources=("beam",))


def test_the_fit_keeps_the_candidate_shaped_like_the_input(shapes):
    """The input is a scan of the plate (moved, scaled); the decoder's own guess is the
    cylinder, the index holds the plate and a vector that builds nothing: the plate wins, by
    its fit to the input alone; the broken candidate fails by itself."""
    from deepcad_lit.data.retrieval import RetrievalIndex
    from deepcad_lit.lit.fit import FitOptions, fit_decode
    module = _Decoder(shapes["cylinder"], shapes["cylinder"])
    index = RetrievalIndex.of(["plate", "broken"], np.zeros((2, 4), np.float32),
                              [shapes["plate"], shapes["broken"]], "x")
    cloud = _cloud_of(shapes["plate"])[None]
    opts = FitOptions(sources=("rules", "retrieval"), retrieval=2, n_points=500, workers=2)
    (choice,) = fit_decode(module, cloud, opts, index)
    assert choice.source == "retrieval plate"
    np.testing.assert_array_equal(choice.vec, shapes["plate"])
    assert (choice.made, choice.built) == (3, 2)
    fits = dict(choice.fits)
    assert fits["retrieval broken"] is None
    assert choice.fit_cd == fits["retrieval plate"] < 0.2 * fits["rules"]
    assert choice.attrs()["fit_source"] == "retrieval plate"


def test_where_no_candidate_builds_the_rules_decode_is_kept_with_the_reason(shapes):
    from deepcad_lit.lit.fit import FitOptions, fit_decode
    module = _Decoder(shapes["broken"], shapes["broken"])
    (choice,) = fit_decode(module, _cloud_of(shapes["plate"])[None],
                           FitOptions(sources=("rules", "argmax"), workers=0))
    assert choice.fit_cd is None and choice.built == 0 and choice.made == 1
    assert choice.source == "rules" and choice.reason
    assert np.isnan(choice.attrs()["fit_cd"])
