"""deepcad_lit.cad.mesh: fresh, deterministic triangle meshes and their tolerance."""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, InvalidSolidError, load_json
from deepcad_lit.cad.mesh import box_diagonal, mesh_tolerance, triangulate
from deepcad_lit.cad.solid import build_solid, export_stl

from conftest import box, cylinder


def signed_volume(verts, tris) -> float:
    t = verts[tris]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6)


def area(verts, tris) -> float:
    t = verts[tris]
    return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def test_fresh_and_deterministic_whatever_was_meshed_before(tmp_path):
    part = cylinder(0.5, 1.0)
    tol = mesh_tolerance(part)
    v0, f0 = triangulate(part, tol, 0.5)
    export_stl(part, tmp_path / "coarse.stl", tolerance=0.2, angular_tolerance=1.5)
    v1, f1 = triangulate(part, tol, 0.5)
    np.testing.assert_array_equal(v0, v1)
    np.testing.assert_array_equal(f0, f1)
    v2, _ = triangulate(part, tol / 4, 0.5)          # a finer tolerance gives a finer mesh
    assert len(v2) > len(v0)


def test_triangles_face_outwards_and_caps_sit_where_they_are():
    # The prism's top cap shares its face with a placement: its nodes must be moved up.
    w, d, h = 2.0, 1.0, 0.5
    verts, tris = triangulate(box(w, d, h), 0.01, 0.5)
    assert tris.dtype == np.int64 and tris.min() >= 0 and tris.max() < len(verts)
    assert signed_volume(verts, tris) == pytest.approx(w * d * h, rel=1e-12)
    assert area(verts, tris) == pytest.approx(2 * (w * d + w * h + d * h), rel=1e-12)
    np.testing.assert_allclose(verts.min(0), [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(verts.max(0), [w, d, h], atol=1e-12)
    assert np.sum(np.abs(verts[:, 2] - h) < 1e-12) >= 4


def test_nodes_on_the_surface_and_chords_within_the_tolerance():
    r, h = 0.5, 1.0
    part = cylinder(r, h)
    tol = mesh_tolerance(part)
    verts, tris = triangulate(part, tol, 0.5)
    radius = np.hypot(verts[:, 0], verts[:, 1])
    assert np.all(radius <= r + 1e-12)
    z = verts[tris][:, :, 2]
    t = tris[np.ptp(z, axis=1) > 0]                      # the side's triangles (not flat in z)
    assert len(t) > 0
    # A side facet is a chord of the circle swept along z; its middle lies deepest inside.
    mid = verts[t].mean(axis=1)
    depth = r - np.hypot(mid[:, 0], mid[:, 1])
    assert np.all(depth >= 0) and np.all(depth <= tol + 1e-12)
    assert signed_volume(verts, tris) == pytest.approx(math.pi * r * r * h, rel=0.01)


def test_box_diagonal_is_the_geometry_s_whatever_mesh_it_carries():
    part = cylinder(0.3, 0.7)
    before = part.bounding_box(optimal=False).diagonal
    assert box_diagonal(part) == before
    triangulate(part, 0.2, 1.5)                          # a coarse mesh left on the shape
    assert box_diagonal(part) == before == part.bounding_box(optimal=False).diagonal
    assert mesh_tolerance(part) == pytest.approx(2e-3 * before, rel=1e-15)


def test_an_empty_part_has_no_tolerance():
    from build123d import Part
    with pytest.raises(InvalidSolidError):
        mesh_tolerance(Part())
    assert box_diagonal(Part()) == 0.0


def _real_vectors(json_dir, step=120):
    out = []
    for path in sorted(json_dir.glob("*.json"))[::step]:
        try:
            out.append((path.name, load_json(path).to_vector("release")))
        except CADFormatError:
            continue
    return out


def test_real_models_mesh_their_solid(deepcad_json_dir):
    done = 0
    for name, vec in _real_vectors(deepcad_json_dir):
        part = build_solid(vec, name=name)
        verts, tris = triangulate(part, mesh_tolerance(part), 0.5)
        assert signed_volume(verts, tris) == pytest.approx(part.volume, rel=0.02), name
        assert area(verts, tris) == pytest.approx(part.area, rel=0.02), name
        done += 1
    assert done >= 8


_CLOUDS = """
import hashlib, sys
from deepcad_lit.cad import load_json
from deepcad_lit.cad.solid import build_solid
from deepcad_lit.cad.points import sample_points
for path in sys.argv[1:]:
    cloud = sample_points(build_solid(load_json(path).to_vector("release")), 500, seed=0)
    print(hashlib.sha256(cloud.tobytes()).hexdigest())
"""


def test_the_same_cloud_in_another_process(deepcad_json_dir):
    """Bit for bit, whatever the memory layout (another process, after other allocations)."""
    paths = []
    for path in sorted(deepcad_json_dir.glob("*.json"))[::200]:
        try:
            load_json(path).to_vector("release")
            paths.append(str(path))
        except CADFormatError:
            continue
    from deepcad_lit.cad.points import sample_points
    junk = [bytearray(997 * k) for k in range(300)]      # shift this process's heap
    here = [hashlib.sha256(sample_points(build_solid(load_json(p).to_vector("release")), 500,
                                         seed=0).tobytes()).hexdigest() for p in paths]
    del junk
    there = subprocess.run([sys.executable, "-c", _CLOUDS, *paths], capture_output=True,
                           text=True, check=True).stdout.split()
    assert len(here) >= 6 and here == there
