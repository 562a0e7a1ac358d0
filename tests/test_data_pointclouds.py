"""Point clouds: surface points with normals, the cache (once, resumable, atomic), noise and
augmentation, the DataModule's point-cloud option, and the readers of scans and meshes with
their errors on bad input."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import trimesh

from deepcad_lit.cad import CADFormatError, InvalidSolidError, read_vec
from deepcad_lit.cad.frame import frame_cloud
from deepcad_lit.cad.points import (build_and_sample_normals, sample_points,
                                    sample_points_normals, split_points_normals)
from deepcad_lit.cad.solid import build_solid
from deepcad_lit.data import pointclouds as PC
from deepcad_lit.data.datamodule import CADDataModule

N_MODELS = 12


@pytest.fixture(scope="module")
def proc(tmp_path_factory) -> Path:
    """A small procedural data set (cad_json, cad_vec, vectors.h5, split)."""
    from deepcad_lit.data.convert import pack_tree
    from deepcad_lit.data.procedural import generate_dataset
    root = tmp_path_factory.mktemp("proc")
    generate_dataset(root, N_MODELS, seed=0, workers=1)
    pack_tree(root)
    return root


@pytest.fixture(scope="module")
def solid(proc):
    first = sorted((proc / "cad_vec").rglob("*.h5"))[0]
    return build_solid(read_vec(first))


# --- points with normals -------------------------------------------------------------------

def test_points_with_normals_are_the_sampler_points_with_outward_unit_normals(solid):
    cloud = sample_points_normals(solid, 1500, seed=3)
    assert cloud.shape == (1500, 6)
    np.testing.assert_array_equal(cloud[:, :3], sample_points(solid, 1500, seed=3))
    np.testing.assert_allclose(np.linalg.norm(cloud[:, 3:], axis=1), 1.0, atol=1e-9)
    # outward: a point pushed a little along its normal leaves the solid, inward enters it
    # (the kernel's own point classification)
    eps = 2e-3 * float(np.ptp(cloud[:, :3], axis=0).max())
    pick = cloud[::50]
    outside = [solid.is_inside(tuple(p[:3] + eps * p[3:])) for p in pick]
    inside = [solid.is_inside(tuple(p[:3] - eps * p[3:])) for p in pick]
    assert np.mean(outside) < 0.1 and np.mean(inside) > 0.9


def test_the_worker_job_stacks_points_and_normals(proc):
    vec = read_vec(sorted((proc / "cad_vec").rglob("*.h5"))[1])
    stacked = build_and_sample_normals(vec, 300, 0)
    assert stacked.shape == (600, 3) and stacked.dtype == np.float32
    cloud = split_points_normals(stacked)
    np.testing.assert_allclose(cloud, sample_points_normals(build_solid(vec), 300, 0),
                               atol=1e-6)
    with pytest.raises(ValueError):
        split_points_normals(np.zeros((5, 3)))


# --- the cache ------------------------------------------------------------------------------

CALLS: list[str] = []


def fake_job(item, n_points, seed):
    """A stand-in for the kernel: a cloud made from the item's name (or its failure)."""
    name = str(item)
    CALLS.append(name)
    if name.endswith("bad"):
        raise InvalidSolidError("no volume", name)
    if name.endswith("stop"):
        raise KeyboardInterrupt                  # the run killed here
    rng = np.random.default_rng(sum(name.encode()))
    pts = rng.uniform(-1, 1, (n_points, 3))
    nrm = rng.normal(size=(n_points, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.concatenate([pts, nrm]).astype(np.float32)


def _items(names, folder: Path):
    """{id: an input file} (the workers hash the file's bytes into the cloud's key)."""
    items = {}
    for n in names:
        (folder / n).write_text(n)
        items[f"0000/{n}"] = str(folder / n)
    return items


def test_cache_is_made_once_and_records_failures(tmp_path):
    path = tmp_path / "points_json_64.h5"
    CALLS.clear()
    report = PC.build_point_cache(path, _items(["a", "b", "c_bad", "d"], tmp_path), n_points=64,
                                  workers=0, chunk=2, job=fake_job)
    assert (report.sampled, report.failed) == (3, 1)
    assert len(CALLS) == 4
    store = PC.PointCloudStore(path)
    assert len(store) == 3 and "0000/c_bad" not in store
    assert store.failed == {"0000/c_bad": f"no volume: {tmp_path / 'c_bad'}"} or \
        list(store.failed) == ["0000/c_bad"]
    cloud = store.get("0000/b")
    assert cloud.shape == (64, 6) and cloud.dtype == np.float32
    np.testing.assert_array_equal(cloud, split_points_normals(fake_job(str(tmp_path / "b"), 64, 0)))
    # a rerun samples nothing, not even the failure; a new id alone is sampled
    CALLS.clear()
    again = PC.build_point_cache(path, _items(["a", "b", "c_bad", "d"], tmp_path), n_points=64,
                                 workers=0, job=fake_job)
    assert again.sampled == 0 and CALLS == []
    more = PC.build_point_cache(path, _items(["a", "e"], tmp_path), n_points=64, workers=0,
                                job=fake_job)
    assert more.sampled == 1 and CALLS == [str(tmp_path / "e")]
    assert len(PC.PointCloudStore(path)) == 4
    with pytest.raises(ValueError, match="seed"):
        PC.build_point_cache(path, _items(["f"], tmp_path), n_points=64, seed=1, workers=0,
                             job=fake_job)


def test_a_killed_run_leaves_no_cache_and_the_next_run_resumes(tmp_path):
    path = tmp_path / "points_json_32.h5"
    names = ["a", "b", "c", "d", "e_stop", "f", "g"]
    CALLS.clear()
    with pytest.raises(KeyboardInterrupt):
        PC.build_point_cache(path, _items(names, tmp_path), n_points=32, workers=0, chunk=2,
                             job=fake_job)
    assert not path.exists()                                # nothing reads as complete
    partial = path.with_name(PC.PARTIAL_PREFIX + path.name)
    ids, failed, attrs = PC.read_cache_index(partial)
    assert ids == ["0000/a", "0000/b", "0000/c", "0000/d"] and not attrs["complete"]
    with pytest.raises(FileNotFoundError):
        PC.PointCloudStore(path)
    CALLS.clear()
    names[4] = "e"
    report = PC.build_point_cache(path, _items(names, tmp_path), n_points=32, workers=0, chunk=2,
                                  job=fake_job)
    assert CALLS == [str(tmp_path / n) for n in "efg"]      # only what was missing
    assert report.sampled == 3 and not partial.exists()
    store = PC.PointCloudStore(path)
    assert len(store) == 7 and store.attrs["complete"]
    # an unreadable partial file is discarded, not trusted
    partial.write_bytes(b"not hdf5")
    PC.build_point_cache(path, _items(["h"], tmp_path), n_points=32, workers=0, job=fake_job)
    assert len(PC.PointCloudStore(path)) == 8


def test_cache_through_the_workers_on_real_solids(proc, tmp_path):
    vecs = {p.stem: read_vec(p) for p in sorted((proc / "cad_vec").rglob("*.h5"))[:3]}
    path = tmp_path / "points_vec_256.h5"
    report = PC.build_point_cache(path, vecs, n_points=256, source="vec", workers=1)
    assert report.sampled == 3 and report.failed == 0
    store = PC.PointCloudStore(path)
    for mid, vec in vecs.items():
        cloud = store.get(mid)
        np.testing.assert_allclose(cloud, sample_points_normals(build_solid(vec), 256, 0),
                                   atol=1e-6)


# --- noise and augmentation ----------------------------------------------------------------

def test_noise_moves_points_along_their_normals_only():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (500, 3))
    nrm = rng.normal(size=(500, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cloud = np.concatenate([pts, nrm], 1)
    noisy = PC.perturb_cloud(cloud, np.random.default_rng(1), noise=0.02)
    shift = noisy[:, :3] - pts
    along = (shift * nrm).sum(1)
    np.testing.assert_allclose(shift, along[:, None] * nrm, atol=1e-6)
    assert np.abs(along).max() <= 0.02 + 1e-6 and np.abs(along).max() > 0.015
    np.testing.assert_array_equal(noisy[:, 3:], cloud[:, 3:].astype(np.float32))
    np.testing.assert_array_equal(noisy, PC.perturb_cloud(cloud, np.random.default_rng(1),
                                                          noise=0.02))
    np.testing.assert_array_equal(PC.perturb_cloud(cloud, rng), cloud.astype(np.float32))


def test_rotation_and_scale_augmentation():
    rng = np.random.default_rng(0)
    rot = PC.random_rotation(rng, 30)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    angle = np.degrees(np.arccos((np.trace(rot) - 1) / 2))
    assert 0 < angle <= 30 + 1e-9
    cloud = np.concatenate([rng.uniform(-1, 1, (100, 3)), np.tile([0, 0, 1.0], (100, 1))], 1)
    out = PC.perturb_cloud(cloud, np.random.default_rng(2), rotate=45, scale=0.1)
    ratio = np.linalg.norm(out[:, :3], axis=1) / np.linalg.norm(cloud[:, :3], axis=1)
    assert np.allclose(ratio, ratio[0], atol=1e-5) and 0.9 <= ratio[0] <= 1.1
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, atol=1e-6)


def test_jitter_anisotropic_scale_and_noise_of_a_random_amplitude():
    rng = np.random.default_rng(0)
    nrm = rng.normal(size=(400, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cloud = np.concatenate([rng.uniform(-0.7, 0.7, (400, 3)), nrm], 1)
    jit = PC.perturb_cloud(cloud, np.random.default_rng(1), jitter=0.01)
    shift = jit[:, :3] - cloud[:, :3]
    assert 0.008 < shift.std() < 0.012                    # Gaussian, every coordinate
    np.testing.assert_array_equal(jit[:, 3:], cloud[:, 3:].astype(np.float32))
    # per-axis scale: each axis its own factor; the normals by the inverse, renormalised
    aniso = PC.perturb_cloud(cloud, np.random.default_rng(2), anisotropic=0.1)
    factors = aniso[:, :3] / cloud[:, :3]
    assert np.allclose(factors, factors[0], atol=1e-4)
    assert ((0.9 <= factors[0]) & (factors[0] <= 1.1)).all() and np.ptp(factors[0]) > 1e-3
    want = cloud[:, 3:] / factors[0]
    np.testing.assert_allclose(aniso[:, 3:], want / np.linalg.norm(want, axis=1,
                                                                   keepdims=True), atol=1e-5)
    # noise along the normal with the cloud's own amplitude in [0, a]: clean to noisy
    amplitudes = []
    for seed in range(40):
        out = PC.perturb_cloud(cloud, np.random.default_rng(seed), noise_up_to=0.02)
        along = ((out[:, :3] - cloud[:, :3]) * cloud[:, 3:]).sum(1)
        np.testing.assert_allclose(out[:, :3] - cloud[:, :3], along[:, None] * cloud[:, 3:],
                                   atol=1e-6)
        amplitudes.append(np.abs(along).max())
    assert max(amplitudes) <= 0.02 + 1e-6 and min(amplitudes) < 0.005 < 0.015 < max(amplitudes)


def test_subsample_draws_distinct_points_of_a_dense_cloud():
    cloud = np.random.default_rng(0).uniform(size=(8192, 6)).astype(np.float32)
    a = PC.subsample_cloud(cloud, 2048, np.random.default_rng(1))
    b = PC.subsample_cloud(cloud, 2048, np.random.default_rng(2))
    assert a.shape == (2048, 6) and len({tuple(r) for r in a}) == 2048
    rows = {tuple(r) for r in cloud}
    assert all(tuple(r) in rows for r in a)
    assert len({tuple(r) for r in a} & {tuple(r) for r in b}) < 1024   # other points
    np.testing.assert_array_equal(PC.subsample_cloud(cloud[:100], 2048,
                                                     np.random.default_rng(1)), cloud[:100])
    assert not PC.CloudPerturbation().active
    assert PC.CloudPerturbation(subsample=2048).active


# --- the DataModule ----------------------------------------------------------------------------

def test_datamodule_without_points_is_unchanged(proc):
    dm = CADDataModule(root=str(proc), batch_size=4)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    assert set(batch) == {"command", "args", "vec", "id"}
    assert dm.points is None and not list(proc.glob("points_*.h5"))


def test_datamodule_with_point_clouds(proc, tmp_path):
    cache = tmp_path / "clouds.h5"
    opts = {"n": 128, "noise": 0.02, "cache": str(cache), "workers": 1, "progress": False}
    dm = CADDataModule(root=str(proc), batch_size=4, points=opts, max_train=4)
    dm.prepare_data()
    assert cache.is_file()
    dm.setup()
    n_ids = sum(len(v) for v in dm.split_ids.values())
    assert len(PC.PointCloudStore(cache)) == n_ids          # the selected ids only
    train = next(iter(dm.train_dataloader()))
    assert train["points"].shape == (4, 128, 6) and train["points"].dtype.is_floating_point
    # the box frame (the default): each cloud as drawn (noise included) centred, at 0.75
    assert dm.points["frame"] == "bbox"
    for cloud in train["points"].numpy():
        lo, hi = cloud[:, :3].min(0), cloud[:, :3].max(0)
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
        assert (hi - lo).max() / 2 == pytest.approx(0.75, rel=1e-5)
    # frame=dataset: the same draws in the cache's frame, which the box frame maps in
    as_cached = CADDataModule(root=str(proc), batch_size=4, points={**opts, "frame": "dataset"},
                              max_train=4)
    as_cached.setup()
    raw = next(iter(as_cached.train_dataloader()))
    assert raw["id"] == train["id"]
    for cloud, framed in zip(raw["points"].numpy(), train["points"].numpy()):
        np.testing.assert_allclose(frame_cloud(cloud, "bbox"), framed, atol=1e-6)
    # noise: one fixed draw per test model, a new one per training epoch
    test = [b["points"] for b in dm.test_dataloader()]
    again = [b["points"] for b in dm.test_dataloader()]
    assert all((a == b).all() for a, b in zip(test, again))
    loader = dm.train_dataloader()
    e0 = {i: p for b in loader for i, p in zip(b["id"], b["points"])}
    e1 = {i: p for b in loader for i, p in zip(b["id"], b["points"])}
    assert all(not (e0[i] == e1[i]).all() for i in e0)
    clean = PC.PointCloudStore(cache)
    mid = raw["id"][0]
    shift = (raw["points"][0, :, :3].numpy() - clean.get(mid)[:, :3])
    assert 0 < np.abs(shift).max() <= 0.02 + 1e-5
    # ids without a cloud are left out of their split
    with h5py.File(cache, "r") as f:
        assert int(f.attrs["n_done"]) == n_ids
    opts2 = {**opts, "noise": 0.0}
    dm2 = CADDataModule(root=str(proc), batch_size=4, points=opts2, max_train=4,
                        ids=dm.split_ids["train"][:2] + dm.split_ids["test"])
    dm2.setup()
    assert len(dm2.split_ids["train"]) == 2


def test_datamodule_draws_a_new_subset_of_a_dense_pool_each_epoch(proc, tmp_path):
    cache = tmp_path / "pool.h5"
    # the cache's frame, so that a drawn point can be found in the pool
    opts = {"n": 256, "subsample": 64, "jitter": 0.005, "anisotropic": 0.05,
            "noise_up_to": 0.02, "frame": "dataset", "cache": str(cache), "workers": 1,
            "progress": False}
    dm = CADDataModule(root=str(proc), batch_size=4, points=opts, max_train=4)
    dm.prepare_data()
    dm.setup()
    pool = PC.PointCloudStore(cache)
    assert pool.n_points == 256
    # validation / test: one fixed draw of 64 of the pool's points, unperturbed
    val = [b for b in dm.val_dataloader()]
    again = [b for b in dm.val_dataloader()]
    for b, b2 in zip(val, again):
        assert b["points"].shape[1] == 64 and (b["points"] == b2["points"]).all()
        for mid, pts in zip(b["id"], b["points"].numpy()):
            rows = {tuple(r) for r in pool.get(mid)}
            assert all(tuple(r) in rows for r in pts)
    # training: another subset each epoch, and perturbed (no row is the pool's)
    loader = dm.train_dataloader()
    e0 = {i: p for b in loader for i, p in zip(b["id"], b["points"])}
    e1 = {i: p for b in loader for i, p in zip(b["id"], b["points"])}
    assert all(e0[i].shape == (64, 6) and not (e0[i] == e1[i]).all() for i in e0)
    mid = next(iter(e0))
    rows = {tuple(r) for r in pool.get(mid)}
    assert not any(tuple(r) in rows for r in e0[mid].numpy())
    assert dm.perturbation("test") == PC.CloudPerturbation(subsample=64)


def test_point_options_are_checked(proc):
    with pytest.raises(ValueError, match="unknown point-cloud options"):
        CADDataModule(root=str(proc), points={"noize": 0.02})
    with pytest.raises(ValueError, match="source"):
        CADDataModule(root=str(proc), points={"source": "mesh"})
    with pytest.raises(ValueError, match="points.frame='centred'"):
        CADDataModule(root=str(proc), points={"frame": "centred"})


# --- readers --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def mesh(solid):
    """The test solid as a mesh at another scale and place (a scan's frame)."""
    from deepcad_lit.cad.points import to_trimesh
    m = to_trimesh(solid)
    m.apply_scale(40.0)
    m.apply_translation([100.0, -20.0, 5.0])
    return m


def _box(pts):
    return np.stack([pts.min(0), pts.max(0)])


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply_mesh", "ply", "xyz", "xyz6", "npy", "npy6"])
def test_readers_on_each_format(fmt, mesh, tmp_path):
    surface, faces = trimesh.sample.sample_surface(mesh, 5000, seed=1)
    normals = mesh.face_normals[faces]
    path = tmp_path / f"input.{fmt.replace('_mesh', '').rstrip('6')}"
    if fmt in ("stl", "obj", "ply_mesh"):
        mesh.export(path)
    elif fmt == "ply":
        trimesh.PointCloud(surface).export(path)
    elif fmt.startswith("xyz"):
        np.savetxt(path, np.concatenate([surface, normals], 1) if fmt == "xyz6" else surface)
    else:
        np.save(path, np.concatenate([surface, normals], 1) if fmt == "npy6" else surface)
    pts, nrm = PC.read_point_cloud(path, n_points=2048, seed=0)
    assert pts.shape == (2048, 3)
    assert (nrm is not None) == (fmt in ("stl", "obj", "ply_mesh", "xyz6", "npy6"))
    if nrm is not None:
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    # the file's own frame: inside the mesh's box, spanning most of it
    box, want = _box(pts), mesh.bounds
    assert (box[0] >= want[0] - 1e-3).all() and (box[1] <= want[1] + 1e-3).all()
    assert (np.ptp(pts, 0) > 0.9 * np.ptp(want, 0)).all()
    np.testing.assert_array_equal(pts, PC.read_point_cloud(path, n_points=2048, seed=0)[0])


def test_small_clouds_are_topped_up_and_large_ones_subsampled(tmp_path):
    pts = np.random.default_rng(0).uniform(size=(100, 3))
    np.save(tmp_path / "small.npy", pts)
    out, _ = PC.read_point_cloud(tmp_path / "small.npy", n_points=256)
    np.testing.assert_array_equal(out[:100], pts)               # all of them, then repeats
    assert {tuple(p) for p in out} == {tuple(p) for p in pts}
    big = np.random.default_rng(1).uniform(size=(5000, 3))
    np.save(tmp_path / "big.npy", big)
    out, _ = PC.read_point_cloud(tmp_path / "big.npy", n_points=256)
    assert len({tuple(p) for p in out}) == 256


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    files = {}
    (tmp_path / "empty.ply").write_bytes(b"")
    files["empty"] = (tmp_path / "empty.ply", "empty file")
    nan = np.random.default_rng(0).uniform(size=(100, 3))
    nan[7, 1] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    files["nan npy"] = (tmp_path / "nan.npy", "NaN")
    np.savetxt(tmp_path / "nan.xyz", nan)
    files["nan xyz"] = (tmp_path / "nan.xyz", "NaN")
    # a mesh with no faces: an STL of zero triangles, an OBJ of vertices only
    (tmp_path / "nofaces.stl").write_bytes(b"\0" * 80 + (0).to_bytes(4, "little"))
    files["no faces stl"] = (tmp_path / "nofaces.stl", "no faces")
    (tmp_path / "nofaces.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n")
    files["no faces obj"] = (tmp_path / "nofaces.obj", "no faces")
    np.savetxt(tmp_path / "three.xyz", np.eye(3))
    files["3 points"] = (tmp_path / "three.xyz", "3 points")
    (tmp_path / "scan.pcd").write_text("1 2 3\n")
    files["unknown extension"] = (tmp_path / "scan.pcd", "unknown extension")
    np.save(tmp_path / "same.npy", np.ones((50, 3)))
    files["one place"] = (tmp_path / "same.npy", "same place")
    np.save(tmp_path / "wide.npy", np.zeros((50, 4)))
    files["wrong width"] = (tmp_path / "wide.npy", "(N, 3)")
    (tmp_path / "words.xyz").write_text("a b c\n" * 20)
    files["not numbers"] = (tmp_path / "words.xyz", "not numbers")
    return files


def test_bad_input_gets_one_clear_error_naming_the_file(tmp_path):
    for what, (path, reason) in _bad_inputs(tmp_path).items():
        with pytest.raises(PC.PointCloudInputError) as info:
            PC.read_point_cloud(path)
        message = str(info.value)
        assert str(path) in message and reason in message, (what, message)
        assert isinstance(info.value, ValueError)


def test_a_training_cloud_and_a_scan_of_the_same_part_are_read_alike(deepcad_json_dir,
                                                                     tmp_path):
    """A cached cloud of a real model (dataset frame, not centred) put in the box frame, and
    an STL of the same part x 37, moved, read as task=pc2cad reads a scan: the same cloud up
    to sampling (their Chamfer distance is that of two samples of one frame); in the
    dataset frame the training cloud is 20x farther from the scan."""
    from deepcad_lit.cad import load_json
    from deepcad_lit.cad.points import to_trimesh
    from deepcad_lit.metrics.functional import chamfer_distance
    from deepcad_lit.tasks.pc2cad import Input, prepare_input

    def cd(a, b) -> float:
        return float(chamfer_distance(torch.as_tensor(a[None, :, :3], dtype=torch.float32),
                                      torch.as_tensor(b[None, :, :3], dtype=torch.float32))[0])

    solid = build_solid(load_json(deepcad_json_dir / "00010065.json").normalize())
    cloud = sample_points_normals(solid, 2048, seed=0).astype(np.float32)   # as cached
    train = PC.CloudPerturbation(frame="bbox")(cloud, np.random.default_rng(0))
    mesh = to_trimesh(solid)
    mesh.apply_scale(37.0)
    mesh.apply_translation([-60.0, 80.0, 12.0])
    mesh.export(tmp_path / "part.stl")
    scan = Input(tmp_path / "part.stl", "part")
    prepare_input(scan, 2048, 0, "bbox")
    floor = cd(cloud, sample_points_normals(solid, 2048, seed=5))    # two samples, one frame
    assert cd(train, scan.points) < 1.5 * floor
    assert cd(cloud, scan.points) > 20 * cd(train, scan.points)
    for pts in (train[:, :3], scan.points):
        lo, hi = pts.min(0), pts.max(0)
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
        assert (hi - lo).max() / 2 == pytest.approx(0.75, rel=1e-6)


# --- non-finite numbers in scans and meshes of a real model ---------------

NON_FINITE = {"NaN": np.nan, "Infinity": np.inf, "-Infinity": -np.inf}
XYZ = ("x", "y", "z")


def _token(value: float) -> str:
    return {"NaN": "nan", "Infinity": "inf", "-Infinity": "-inf"}[_spelled(value)]


def _spelled(value: float) -> str:
    return "NaN" if np.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def _ply(path: Path, columns: dict[str, np.ndarray], faces=None, binary=False) -> None:
    """A PLY file of one vertex element with float ``columns`` (and triangle ``faces``)."""
    n = len(next(iter(columns.values())))
    head = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
            f"element vertex {n}"] + [f"property float {c}" for c in columns]
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    table = np.stack(list(columns.values()), axis=1).astype("<f4")
    with open(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode())
        if binary:
            f.write(table.tobytes())
            if faces is not None:
                rec = np.dtype([("n", "u1"), ("v", "<i4", 3)])
                out = np.zeros(len(faces), rec)
                out["n"], out["v"] = 3, faces
                f.write(out.tobytes())
        else:
            for row in table:
                f.write((" ".join(_token(v) if not np.isfinite(v) else repr(float(v))
                                  for v in row) + "\n").encode())
            for face in faces if faces is not None else []:
                f.write(("3 " + " ".join(str(int(i)) for i in face) + "\n").encode())


def _stl_binary(path: Path, vertices, faces, normals) -> None:
    rec = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    out = np.zeros(len(faces), rec)
    out["normal"], out["vertices"] = normals, vertices[faces]
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + len(faces).to_bytes(4, "little") + out.tobytes())


def _num(v: float) -> str:
    return _token(v) if not np.isfinite(v) else repr(float(v))


def _stl_ascii(path: Path, vertices, faces, normals) -> None:
    lines = ["solid part"]
    for face, n in zip(faces, normals):
        lines += [f"facet normal {' '.join(_num(v) for v in n)}", "outer loop"]
        lines += [f"vertex {' '.join(_num(v) for v in vertices[i])}" for i in face]
        lines += ["endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid part"]) + "\n")


def _obj(path: Path, vertices, faces, vertex_normals) -> None:
    lines = [f"v {' '.join(_num(c) for c in v)}" for v in vertices]
    lines += [f"vn {' '.join(_num(c) for c in n)}" for n in vertex_normals]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def real_part(deepcad_json_dir):
    """A real model's points with normals and its tessellated mesh (normalised units)."""
    from deepcad_lit.cad import load_json
    from deepcad_lit.cad.points import tessellate

    solid = build_solid(load_json(deepcad_json_dir / "00010065.json").normalize())
    cloud = np.asarray(sample_points_normals(solid, 64, 0), np.float64)
    vertices, faces = tessellate(solid)
    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    return {"points": cloud[:, :3], "normals": cloud[:, 3:], "vertices": mesh.vertices.copy(),
            "faces": mesh.faces.copy(), "face_normals": mesh.face_normals.copy(),
            "vertex_normals": mesh.vertex_normals.copy()}


def _cases(part):
    """(file name, writer(path, value), expected entity and field) for every kind of numeric
    field of every format: points and normals of clouds, vertices of meshes, the STL facet
    normals and the OBJ normals a mesh reader would drop."""
    pts, nrm = part["points"], part["normals"]
    v, f, fn, vn = part["vertices"], part["faces"], part["face_normals"], part["vertex_normals"]
    cases = []
    cloud = np.concatenate([pts, nrm], axis=1)
    names = XYZ + ("nx", "ny", "nz")
    for c, name in enumerate(names):
        i = 5 + c

        def xyz(path, value, i=i, c=c):
            a = cloud.copy()
            a[i, c] = value
            np.savetxt(path, a, header="a real model's points and normals")
        cases.append(("scan.xyz", xyz, f"point {i} (line {i + 2}), {name}"))

        def npy(path, value, i=i, c=c):
            a = cloud.copy()
            a[i, c] = value
            np.save(path, a)
        cases.append(("scan.npy", npy, f"point {i}, {name}"))

        for binary in (False, True):
            def ply(path, value, i=i, c=c, binary=binary):
                a = cloud.copy()
                a[i, c] = value
                _ply(path, dict(zip(names, a.T)), binary=binary)
            cases.append((f"scan_{'bin' if binary else 'ascii'}.ply", ply,
                          f"vertex {i}, {name}"))
    for c, name in enumerate(XYZ):
        i = 3 + c

        def ply_mesh(path, value, i=i, c=c):
            a = v.copy()
            a[i, c] = value
            _ply(path, dict(zip(XYZ, a.T)), faces=f, binary=True)
        cases.append(("mesh.ply", ply_mesh, f"vertex {i}, {name}"))

        for writer, suffix, at in ((_stl_binary, "bin", ""), (_stl_ascii, "ascii", "line")):
            k = 2 + c

            def stl_normal(path, value, k=k, c=c, writer=writer):
                n = fn.copy()
                n[k, c] = value
                writer(path, v, f, n)
            line = f" (line {2 + 7 * k})" if at else ""
            cases.append((f"mesh_{suffix}.stl", stl_normal, f"facet {k}{line}, normal {name}"))

            def stl_vertex(path, value, k=k, c=c, writer=writer):
                a = v.copy()
                a[f[k, 1], c] = value                 # the facet's corner 1
                writer(path, a, f, fn)
            first = int(np.flatnonzero((f == f[k, 1]).any(axis=1))[0])   # first facet using it
            corner = int(np.flatnonzero(f[first] == f[k, 1])[0])
            line = f" (line {2 + 7 * first + 2 + corner})" if at else ""
            uses = int((f == f[k, 1]).sum())      # a binary STL repeats it in every facet
            more = f" (and {uses - 1} more)" if uses > 1 and not at else ""
            cases.append((f"mesh_{suffix}.stl", stl_vertex,
                          f"facet {first}{line}, vertex {corner} {name}{more}"))

        def obj_vertex(path, value, i=i, c=c):
            a = v.copy()
            a[i, c] = value
            _obj(path, a, f, vn)
        cases.append(("mesh.obj", obj_vertex, f"vertex {i} (line {i + 1}), {name}"))

        def obj_normal(path, value, i=i, c=c):
            a = vn.copy()
            a[i, c] = value
            _obj(path, v, f, a)
        cases.append(("mesh.obj", obj_normal,
                      f"vertex normal {i} (line {len(v) + i + 1}), {name}"))
    return cases


def test_non_finite_numbers_of_scans_and_meshes_are_named(real_part, tmp_path):
    cases = _cases(real_part)
    for name, write, where in cases:
        path = tmp_path / name
        write(path, 0.25)                         # finite: the file reads
        pts, normals = PC.read_point_cloud(path, n_points=32)
        assert np.isfinite(pts).all()
        if name.startswith("scan"):               # its normals too (ASCII PLY included)
            assert normals is not None and np.isfinite(normals).all(), name
        for spelled, value in NON_FINITE.items():
            write(path, value)
            with pytest.raises(PC.PointCloudInputError) as info:
                PC.read_point_cloud(path, n_points=32)
            message = str(info.value)
            # a record the reader scans as text is named by the file's own token
            raw = name in ("mesh.obj", "mesh_ascii.stl")
            spelled_as = _token(value) if raw else spelled
            assert message == f"{path}: non-finite number {spelled_as} in {where}", (name,
                                                                                    message)
            assert isinstance(info.value, CADFormatError)
