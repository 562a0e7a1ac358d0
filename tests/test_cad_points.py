"""deepcad_lit.cad.points: uniform, deterministic surface points on solids."""

from __future__ import annotations

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, InvalidSolidError, load_json
from deepcad_lit.cad.points import mesh_tolerance, sample_points, tessellate, to_trimesh
from deepcad_lit.cad.solid import build_solid, export_stl

from conftest import box, cylinder


def test_shape_dtype_and_determinism():
    part = box(2.0, 1.0, 0.5)
    a = sample_points(part, 2000, seed=0)
    assert a.shape == (2000, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, sample_points(part, 2000, seed=0))
    assert not np.allclose(a, sample_points(part, 2000, seed=1))
    assert sample_points(part, 17, seed=3).shape == (17, 3)


def test_points_do_not_depend_on_an_earlier_mesh(tmp_path):
    # Meshing is done afresh: an STL export with a coarse mesh in between changes nothing.
    part = cylinder(0.5, 1.0)
    a = sample_points(part, 500, seed=4)
    export_stl(part, tmp_path / "coarse.stl", tolerance=0.2, angular_tolerance=1.5)
    np.testing.assert_array_equal(a, sample_points(part, 500, seed=4))


def test_points_lie_on_the_surface_within_the_mesh_tolerance():
    r, h = 0.5, 1.0
    part = cylinder(r, h)
    tol = mesh_tolerance(part)
    pts = sample_points(part, 4000, seed=0)
    radius = np.hypot(pts[:, 0], pts[:, 1])
    on_cap = (np.abs(pts[:, 2]) < 1e-9) | (np.abs(pts[:, 2] - h) < 1e-9)
    assert np.all(radius <= r + 1e-9)
    assert np.all(r - radius[~on_cap] <= tol + 1e-12)        # the side: within the chordal deviation
    # Uniform by area: the caps hold 2 pi r^2 / (2 pi r^2 + 2 pi r h) of the points.
    assert on_cap.mean() == pytest.approx(r / (r + h), abs=0.03)


def test_uniform_by_area_on_a_box():
    w, d, h = 2.0, 1.0, 0.5
    pts = sample_points(box(w, d, h), 6000, seed=2)
    on_z = (np.abs(pts[:, 2]) < 1e-9) | (np.abs(pts[:, 2] - h) < 1e-9)
    total = 2 * (w * d + w * h + d * h)
    assert on_z.mean() == pytest.approx(2 * w * d / total, abs=0.02)


def test_tolerance_is_relative_to_the_size():
    small, large = box(1.0, 1.0, 1.0), box(10.0, 10.0, 10.0)
    assert mesh_tolerance(large) == pytest.approx(10 * mesh_tolerance(small), rel=1e-6)
    verts, tris = tessellate(small)
    assert verts.shape[1] == 3 and tris.shape[1] == 3 and tris.max() < len(verts)
    mesh = to_trimesh(small)
    assert mesh.area == pytest.approx(6.0, rel=1e-9)
    assert mesh.volume == pytest.approx(1.0, rel=1e-9)          # faces oriented outwards


def test_empty_part_is_an_invalid_solid():
    from build123d import Part
    with pytest.raises(InvalidSolidError):
        sample_points(Part(), 10)


def test_real_models_in_normalised_units(deepcad_json_dir):
    done = 0
    for path in sorted(deepcad_json_dir.glob("*.json"))[::150]:
        try:
            vec = load_json(path).to_vector("release")
        except CADFormatError:
            continue
        part = build_solid(vec, name=path.name)
        pts = sample_points(part, 2000, seed=0)
        bb = part.bounding_box(optimal=True)
        slack = mesh_tolerance(part) + 1e-9
        assert pts.shape == (2000, 3) and np.all(np.isfinite(pts))
        assert np.all(pts >= np.array([bb.min.X, bb.min.Y, bb.min.Z]) - slack)
        assert np.all(pts <= np.array([bb.max.X, bb.max.Y, bb.max.Z]) + slack)
        assert np.all(np.abs(pts) <= 1.0 + slack)                  # the [-1, 1] cube
        np.testing.assert_array_equal(pts, sample_points(part, 2000, seed=0))
        done += 1
    assert done >= 5


def test_uniform_inside_each_face_and_normals_outward():
    # On the top face of a box, x and y are uniform; every normal is the face's outward one.
    from deepcad_lit.cad.points import sample_points_normals
    w, d, h = 2.0, 1.0, 0.5
    cloud = sample_points_normals(box(w, d, h), 20000, seed=5)
    pts, normals = cloud[:, :3], cloud[:, 3:]
    top = np.abs(pts[:, 2] - h) < 1e-9
    np.testing.assert_allclose(normals[top], np.tile([0, 0, 1.0], (top.sum(), 1)), atol=1e-12)
    for axis, size in ((0, w), (1, d)):
        counts, _ = np.histogram(pts[top, axis], bins=8, range=(0, size))
        expected = top.sum() / 8
        assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected)), counts
    # outward: the normal points away from the box's centre on every face
    assert np.all(np.einsum("ij,ij->i", normals, pts - [w / 2, d / 2, h / 2]) > 0)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)


def test_draws_follow_the_seed_not_the_call_history():
    part = cylinder(0.4, 0.3)
    a = sample_points(part, 1000, seed=7)
    sample_points(box(1.0, 1.0, 1.0), 100, seed=7)          # other work in between
    np.testing.assert_array_equal(a, sample_points(part, 1000, seed=7))
