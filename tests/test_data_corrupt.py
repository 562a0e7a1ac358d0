"""Scan-like corruptions of the training clouds (deepcad_lit.data.corrupt): each keeps the
count, removes or moves what it says, off is bitwise the clean cloud, a seed reproduces it;
the DataModule gives them to the training split only and checks their options; the
experiment that turns them all on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.data import corrupt as C
from deepcad_lit.data.datamodule import CADDataModule
from deepcad_lit.data.pointclouds import CloudPerturbation

ROOT = Path(__file__).resolve().parents[1]


def _cube_cloud(n: int, seed: int = 0) -> np.ndarray:
    """(n, 6) points uniform on the surface of an off-centre box, with outward normals (the
    cache's layout and frame: not centred)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-0.2, -0.5, 0.0]), np.array([0.6, 0.3, 0.4])
    face = rng.integers(6, size=n)
    axis, side = face % 3, face // 3
    pts = rng.uniform(lo, hi, size=(n, 3))
    pts[np.arange(n), axis] = np.where(side == 1, hi[axis], lo[axis])
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = np.where(side == 1, 1.0, -1.0)
    return np.concatenate([pts, nrm], 1).astype(np.float32)


@pytest.fixture(scope="module")
def pool() -> np.ndarray:
    return _cube_cloud(4096)


@pytest.fixture(scope="module")
def real_pool(deepcad_json_dir) -> np.ndarray:
    """A dense pool of a real model's surface, as the cache holds it (dataset frame)."""
    from deepcad_lit.cad import load_json
    from deepcad_lit.cad.points import sample_points_normals
    from deepcad_lit.cad.solid import build_solid
    solid = build_solid(load_json(deepcad_json_dir / "00010065.json").normalize())
    return sample_points_normals(solid, 4096, seed=0).astype(np.float32)


def _rows(cloud: np.ndarray) -> set:
    return {tuple(r) for r in np.asarray(cloud, np.float32)}


def _only(**kw) -> C.ScanCorruption:
    return C.ScanCorruption(**kw)


# --- the pure pieces ---------------------------------------------------------------------------

def test_facing_away_and_in_ball_are_what_they_say(pool):
    v = np.array([0.0, 0.0, 1.0])
    away = C.facing_away(pool[:, 3:], v, 90.0)
    np.testing.assert_array_equal(away, pool[:, 5] < 0)      # the box's bottom face only
    assert not C.facing_away(pool[:, 3:], v, 0.0).any()
    centre, radius = pool[7, :3], 0.25
    inside = C.in_ball(pool[:, :3], centre, radius)
    np.testing.assert_array_equal(inside, np.linalg.norm(pool[:, :3] - centre, axis=1) < radius)


def test_density_keep_probability_spans_one_to_one_over_the_contrast(pool):
    field = C.DensityField.draw(np.random.default_rng(3))
    p = C.density_keep_probability(pool[:, :3], field, 10.0)
    assert p.max() == pytest.approx(1.0) and p.min() == pytest.approx(0.1)
    np.testing.assert_array_equal(C.density_keep_probability(pool[:, :3], field, 1.0), 1.0)
    # the field is a property of the part's box: the same in a moved and scaled copy
    np.testing.assert_allclose(field(pool[:, :3] * 30 + 5), field(pool[:, :3]), atol=1e-5)


def test_refill_keeps_the_count_from_the_points_left(pool):
    rng = np.random.default_rng(0)
    keep = np.zeros(len(pool), bool)
    keep[:300] = True
    many = C.refill(pool, keep, 256, rng)                       # enough left: no repeats
    assert many.shape == (256, 6) and len(_rows(many)) == 256 and _rows(many) <= _rows(pool[:300])
    few = C.refill(pool, keep, 1024, rng)                       # too few: all, then repeats
    assert few.shape == (1024, 6) and _rows(few) == _rows(pool[:300])
    # every row kept: the draw of the plain subset
    from deepcad_lit.data.pointclouds import subsample_cloud
    np.testing.assert_array_equal(C.refill(pool, np.ones(len(pool), bool), 512,
                                           np.random.default_rng(4)),
                                  subsample_cloud(pool, 512, np.random.default_rng(4)))


def test_random_rotation_stays_within_its_angle():
    rng = np.random.default_rng(0)
    angles = [C.rotation_degrees(C.random_rotation(rng, 3.0)) for _ in range(200)]
    assert max(angles) <= 3.0 + 1e-9 and max(angles) > 2.5


# --- each corruption through CloudPerturbation ---------------------------------------------------

def _perturbation(corruption, **kw) -> CloudPerturbation:
    return CloudPerturbation(corruption=corruption, **{"frame": "dataset", **kw})


@pytest.mark.parametrize("subsample", [None, 1024])
@pytest.mark.parametrize("kw", [{"density": 1.0}, {"missing_side": 1.0}, {"hole": 1.0},
                                {"misalign": 1.0},
                                {"density": 1.0, "missing_side": 1.0, "hole": 1.0,
                                 "misalign": 1.0}])
def test_each_corruption_keeps_the_count(pool, kw, subsample):
    out = _perturbation(_only(**kw), subsample=subsample)(pool, np.random.default_rng(1))
    assert out.shape == (subsample or len(pool), 6) and out.dtype == np.float32
    assert np.isfinite(out).all()


def test_a_missing_side_leaves_no_point_facing_away_from_the_view(real_pool):
    removed = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        out = _perturbation(_only(missing_side=1.0, missing_side_angle=60.0),
                            subsample=1024)(real_pool, rng)
        # the view direction: the corruption's generator's draw after its coin
        scan = C.child_generator(np.random.default_rng(seed))
        scan.random()
        view = C.random_direction(scan)
        facing = out[:, 3:] @ -view
        assert facing.max() <= np.cos(np.deg2rad(60.0)) + 1e-6
        assert _rows(out) <= _rows(real_pool)                 # refilled from the pool's points
        removed += int((real_pool[:, 3:] @ -view > np.cos(np.deg2rad(60.0))).sum())
    assert removed > 0.1 * len(real_pool)


def test_a_hole_leaves_no_point_inside_its_ball(real_pool):
    half = C.box_centre_half(real_pool[:, :3])[1]
    for seed in range(5):
        out = _perturbation(_only(hole=1.0, hole_radius=0.3), subsample=1024)(
            real_pool, np.random.default_rng(seed))
        scan = C.child_generator(np.random.default_rng(seed))
        scan.random()
        centre = real_pool[int(scan.integers(len(real_pool))), :3]
        dist = np.linalg.norm(out[:, :3] - centre, axis=1)
        assert dist.min() >= 0.3 * half - 1e-6
        assert (np.linalg.norm(real_pool[:, :3] - centre, axis=1) < 0.3 * half).any()


def test_uneven_density_makes_dense_and_sparse_regions(pool):
    for seed in range(3):
        out = _perturbation(_only(density=1.0, density_contrast=20.0), subsample=1024)(
            pool, np.random.default_rng(seed))
        scan = C.child_generator(np.random.default_rng(seed))
        scan.random()
        field = C.DensityField.draw(scan)
        p = C.density_keep_probability(pool[:, :3], field, 20.0)
        # the share of the cloud in the pool's densest fifth against its sparsest fifth
        dense, sparse = p >= np.quantile(p, 0.8), p <= np.quantile(p, 0.2)
        rows = _rows(out)
        share = [np.mean([tuple(r) in rows for r in pool[m]]) for m in (dense, sparse)]
        assert share[0] > 3 * share[1]
        # a plain subset of the same size keeps the two alike
        plain = _rows(CloudPerturbation(subsample=1024)(pool, np.random.default_rng(seed)))
        alike = [np.mean([tuple(r) in plain for r in pool[m]]) for m in (dense, sparse)]
        assert alike[0] < 1.5 * alike[1]


def test_misalignment_turns_by_at_most_its_angle_and_keeps_the_box_frame(real_pool):
    """Rotation before the frame: the cloud is still exactly in the box frame; shift and scale
    after it: its box off the frame's by no more than they say."""
    clean = CloudPerturbation(subsample=1024, frame="bbox")
    for seed in range(5):
        turned = CloudPerturbation(subsample=1024, frame="bbox", corruption=_only(
            misalign=1.0, misalign_degrees=4.0, misalign_shift=0.0, misalign_scale=0.0))(
            real_pool, np.random.default_rng(seed))
        base = clean(real_pool, np.random.default_rng(seed))      # the same points, unturned
        lo, hi = turned[:, :3].min(0), turned[:, :3].max(0)
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
        assert (hi - lo).max() / 2 == pytest.approx(0.75, rel=1e-5)
        # the normals are turned as the points: the rotation between them
        u, _, vt = np.linalg.svd(turned[:, 3:].T.astype(np.float64) @ base[:, 3:])
        rot = u @ vt
        np.testing.assert_allclose(base[:, 3:] @ rot.T, turned[:, 3:], atol=1e-5)
        assert 0 < C.rotation_degrees(rot) <= 4.0 + 1e-4
        shifted = CloudPerturbation(subsample=1024, frame="bbox", corruption=_only(
            misalign=1.0, misalign_degrees=0.0, misalign_shift=0.05, misalign_scale=0.1))(
            real_pool, np.random.default_rng(seed))
        lo, hi = shifted[:, :3].min(0), shifted[:, :3].max(0)
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2
        assert np.abs(centre).max() <= 0.05 + 1e-6 and np.abs(centre).max() > 0
        assert 0.75 * 0.9 - 1e-6 <= half <= 0.75 * 1.1 + 1e-6
        np.testing.assert_allclose((shifted[:, :3] - centre) / half * 0.75, base[:, :3],
                                   atol=1e-5)
        np.testing.assert_array_equal(shifted[:, 3:], base[:, 3:])


def test_a_removal_that_would_leave_too_little_is_not_made(pool):
    huge = _only(hole=1.0, hole_radius=10.0)                    # the ball holds every point
    assert huge.keep(pool, np.random.default_rng(0)) is None
    np.testing.assert_array_equal(
        _perturbation(huge, subsample=512)(pool, np.random.default_rng(2)),
        CloudPerturbation(subsample=512)(pool, np.random.default_rng(2)))


# --- off, unfired, reproducible ----------------------------------------------------------------

def test_off_is_bitwise_the_clean_cloud(real_pool):
    clean = dict(subsample=1024, noise_up_to=0.02, jitter=0.002, frame="bbox")
    for seed in range(3):
        want = CloudPerturbation(**clean)(real_pool, np.random.default_rng(seed))
        for corruption in (None, C.ScanCorruption(),
                           C.ScanCorruption(density_contrast=50, hole_radius=0.5)):
            got = CloudPerturbation(**clean, corruption=corruption)(
                real_pool, np.random.default_rng(seed))
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
    assert not CloudPerturbation(corruption=C.ScanCorruption()).active
    assert CloudPerturbation(corruption=_only(hole=0.1)).active


def test_a_cloud_no_corruption_fires_on_is_bitwise_the_clean_one(real_pool):
    """The corruptions draw from a child generator: the clean draws are the same numbers."""
    clean = CloudPerturbation(subsample=1024, noise_up_to=0.02, frame="bbox")
    on = CloudPerturbation(subsample=1024, noise_up_to=0.02, frame="bbox", corruption=_only(
        density=0.3, missing_side=0.3, hole=0.3, misalign=0.3))
    same = differ = 0
    for seed in range(40):
        got = on(real_pool, np.random.default_rng(seed))
        want = clean(real_pool, np.random.default_rng(seed))
        scan = C.child_generator(np.random.default_rng(seed))
        coins = on.corruption.keep(real_pool, scan) is None
        if coins and not on.corruption.turn(real_pool, scan)[1]:
            np.testing.assert_array_equal(got, want)
            same += 1
        else:
            differ += 1
            assert not np.array_equal(got, want)
    assert same and differ


def test_a_seed_reproduces_the_corrupted_cloud(real_pool):
    every = CloudPerturbation(subsample=1024, noise_up_to=0.02, frame="bbox", corruption=_only(
        density=1.0, missing_side=1.0, hole=1.0, misalign=1.0))
    a = every(real_pool, np.random.default_rng([7, 1]))
    np.testing.assert_array_equal(a, every(real_pool, np.random.default_rng([7, 1])))
    assert not np.array_equal(a, every(real_pool, np.random.default_rng([8, 1])))


# --- the DataModule's options ------------------------------------------------------------------

def test_the_datamodule_corrupts_the_training_clouds_only(tmp_path):
    opts = {"n": 8192, "subsample": 2048, "density": 0.5, "hole": 0.25, "hole_radius": 0.3,
            "misalign": 0.5, "misalign_degrees": 2}
    dm = CADDataModule(root=str(tmp_path), points=opts)
    train = dm.perturbation("train")
    assert train.corruption == C.ScanCorruption(density=0.5, hole=0.25, hole_radius=0.3,
                                                misalign=0.5, misalign_degrees=2.0)
    for split in ("validation", "test"):
        assert dm.perturbation(split) == CloudPerturbation(subsample=2048, frame="bbox")
    # off by default: no corruption anywhere
    plain = CADDataModule(root=str(tmp_path), points={"subsample": 2048})
    assert plain.perturbation("train").corruption is None


def test_corruption_options_are_checked(tmp_path):
    with pytest.raises(ValueError, match="unknown point-cloud options.*'hole_size'"):
        CADDataModule(root=str(tmp_path), points={"hole_size": 0.2})
    with pytest.raises(ValueError, match="points.hole=1.5: a probability"):
        CADDataModule(root=str(tmp_path), points={"hole": 1.5})
    with pytest.raises(ValueError, match="points.density_contrast=0.5"):
        CADDataModule(root=str(tmp_path), points={"density": 1, "density_contrast": 0.5})
    with pytest.raises(ValueError, match="points.misalign_degrees=-1"):
        CADDataModule(root=str(tmp_path), points={"misalign_degrees": -1})


def test_the_task_config_lists_every_corruption_option_off():
    from omegaconf import OmegaConf
    points = OmegaConf.load(ROOT / "conf" / "task" / "train_pc2cad.yaml").points
    assert {k: points[k] for k in C.ScanCorruption.keys()} == C.ScanCorruption.defaults()


def test_the_scanlike_experiment_turns_every_corruption_on(tmp_path):
    from test_train_cli import compose_run
    cfg = compose_run(["task=train_pc2cad", "ae_ckpt=x", "+experiment=pc2cad_scanlike"],
                      tmp_path / "run")
    small = compose_run(["task=train_pc2cad", "ae_ckpt=x", "+experiment=pc2cad_small_data"],
                        tmp_path / "base")
    corruption = C.ScanCorruption.from_options(cfg.points)
    assert all(getattr(corruption, k) > 0 for k in ("density", "missing_side", "hole",
                                                      "misalign"))
    rest = {k: v for k, v in cfg.points.items() if k not in C.ScanCorruption.keys()}
    assert rest == {k: v for k, v in small.points.items() if k not in C.ScanCorruption.keys()}
